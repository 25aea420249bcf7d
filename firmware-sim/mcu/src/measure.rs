//! Measuring on the chip: instructions by SysTick, and the stack's
//! high-water mark by painting. SysTick is also the control period's
//! timer: once [`set_period`] has set it to the period, every wrap runs the
//! control tick (`crate::control_tick`) in its exception.
//!
//! SysTick counts the core clock down from a 24-bit reload; its exception
//! counts the wraps, so [`now`] is a 64-bit tick count. Under QEMU with
//! `-icount shift=0` virtual time advances one nanosecond per instruction and
//! SysTick on the core clock counts at 25 MHz on the mps2-an386 board, so a
//! tick is about 40 instructions: [`calibrate`] measures the exact ratio
//! against a loop of known length. Without `-icount` the counts follow the
//! host's wall clock and mean nothing.

use core::cell::Cell;
use core::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use cortex_m::peripheral::syst::SystClkSource;
use cortex_m::peripheral::{SCB, SYST};
use cortex_m_rt::exception;
use critical_section::Mutex;

/// The counter's largest reload, for measuring before the loop runs.
const MAX_RELOAD: u32 = 0x00FF_FFFF;
static RELOAD: AtomicU32 = AtomicU32::new(MAX_RELOAD);
static WRAPS: AtomicU32 = AtomicU32::new(0);
/// Ticks counted before the last reload change.
static BASE: Mutex<Cell<u64>> = Mutex::new(Cell::new(0));
/// Whether a wrap runs the control tick.
static TICKING: AtomicBool = AtomicBool::new(false);

#[exception]
fn SysTick() {
    WRAPS.fetch_add(1, Ordering::Relaxed);
    if TICKING.load(Ordering::Relaxed) {
        crate::control_tick();
    }
}

/// Start SysTick on the core clock, counting down from its largest reload.
pub fn start(mut syst: SYST) {
    syst.set_clock_source(SystClkSource::Core);
    syst.set_reload(MAX_RELOAD);
    syst.clear_current();
    syst.enable_interrupt();
    syst.enable_counter();
}

/// Wrap every `ticks` SysTick ticks from now on, and run the control tick
/// at every wrap: the control period. [`now`] stays monotonic.
pub fn set_period(ticks: u32) {
    let reload = ticks.clamp(2, MAX_RELOAD + 1) - 1;
    critical_section::with(|cs| {
        let t = now();
        // SAFETY: SysTick's registers, written with interrupts masked; the
        // counter is restarted from the new reload.
        let syst = unsafe { &*SYST::PTR };
        unsafe {
            syst.rvr.write(reload);
            syst.cvr.write(0);
        }
        SCB::clear_pendst();
        WRAPS.store(0, Ordering::Relaxed);
        RELOAD.store(reload, Ordering::Relaxed);
        BASE.borrow(cs).set(t);
        TICKING.store(true, Ordering::Relaxed);
    });
}

/// Stop running the control tick (the counter goes on).
pub fn stop_ticking() {
    TICKING.store(false, Ordering::Relaxed);
}

/// Ticks since [`start`].
pub fn now() -> u64 {
    loop {
        let w = WRAPS.load(Ordering::Acquire);
        let mut cur = SYST::get_current();
        // A wrap whose exception is still pending is counted here (and the
        // counter read again after it, so that it is the wrapped value).
        let pending = SCB::is_pendst_pending();
        if pending {
            cur = SYST::get_current();
        }
        // A wrap counted between the reads: read again.
        if WRAPS.load(Ordering::Acquire) == w {
            let reload = RELOAD.load(Ordering::Relaxed);
            let base = critical_section::with(|cs| BASE.borrow(cs).get());
            let w = w as u64 + pending as u64;
            return base + w * (reload as u64 + 1) + (reload.saturating_sub(cur)) as u64;
        }
    }
}

/// Instructions per 1000 ticks, from a loop of `n` iterations whose body is
/// a known number of instructions (its own cost measured by the
/// difference of two lengths, so the call and read overheads cancel).
pub fn calibrate() -> u64 {
    let t = |n: u32| {
        let t0 = now();
        spin(n);
        now() - t0
    };
    // A first measurement can straddle the counter's first reload (QEMU
    // may count it as a wrap): warm up, then measure.
    t(1000);
    let (a, b) = (t(1_000_000), t(2_000_000));
    // Each iteration of `spin` is 2 instructions (subs, bne).
    (2 * 1_000_000 * 1000) / (b - a).max(1)
}

/// `n` iterations of a two-instruction loop.
#[inline(never)]
fn spin(n: u32) {
    if n == 0 {
        return;
    }
    // SAFETY: only a register is counted down; no memory is touched.
    unsafe {
        core::arch::asm!(
            "2:",
            "subs {0}, {0}, #1",
            "bne 2b",
            inout(reg) n => _,
            options(nomem, nostack),
        );
    }
}

const PAINT: u32 = 0x5A5A_A5A5;

extern "C" {
    static mut __sheap: u32;
    static _stack_start: u32;
}

/// Paint the free RAM between the end of the statics and a little below
/// the current stack pointer, so [`stack_high_water`] can find how deep
/// the stack went. Call first thing in `main`.
pub fn paint_stack() {
    let from = core::ptr::addr_of_mut!(__sheap);
    let sp = cortex_m::register::msp::read() as usize;
    let mut p = from;
    // Leave the live frames alone (256 bytes of margin).
    while (p as usize) + 256 < sp {
        // SAFETY: between the end of .bss/.uninit and below the stack
        // pointer lies unused RAM (no heap in this firmware).
        unsafe { p.write_volatile(PAINT) };
        p = p.wrapping_add(1);
    }
}

/// Bytes of stack used at the deepest so far: from the stack's top down to
/// the lowest word whose paint was overwritten.
pub fn stack_high_water() -> usize {
    let from = core::ptr::addr_of_mut!(__sheap) as *const u32;
    let top = core::ptr::addr_of!(_stack_start) as usize;
    let mut p = from;
    // SAFETY: reads of RAM between the statics' end and the stack's top.
    while (p as usize) < top && unsafe { p.read_volatile() } == PAINT {
        p = p.wrapping_add(1);
    }
    top - p as usize
}

/// Bytes between the statics' end and the stack's top: what the stack may use.
pub fn stack_room() -> usize {
    let from = core::ptr::addr_of_mut!(__sheap) as usize;
    let top = core::ptr::addr_of!(_stack_start) as usize;
    top - from
}
