//! A one-slot mailbox: how the control tick's requests reach the planner
//! task ([`crate::link::Link::requests`]). Only the latest value matters,
//! so a newer one replaces an unread one, like embassy's `Signal`.

/// A one-slot mailbox.
#[derive(Debug)]
pub struct Mailbox<T> {
    slot: Option<T>,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self { slot: None }
    }
}

impl<T> Mailbox<T> {
    /// An empty mailbox.
    pub const fn new() -> Self {
        Self { slot: None }
    }
    /// Post a value, dropping any unread one.
    pub fn post(&mut self, v: T) {
        self.slot = Some(v);
    }
    /// Take the latest value, if any.
    pub fn take(&mut self) -> Option<T> {
        self.slot.take()
    }
    /// Whether a value waits.
    pub fn is_full(&self) -> bool {
        self.slot.is_some()
    }
}
