//! Steered edges, the vocabulary shared by the planners and the steering
//! functions: the controls of one edge ([`Segment`], [`Controls`]) and the
//! [`Steer`] trait that proposes them.
//!
//! Why a module of its own: the S3F-RRT* consumes steered edges and the
//! steering functions produce them (S3F's policy in [`crate::steer`], the
//! host's collocation solver), and neither should depend on the other. Both
//! depend on this module only, so a steering function builds without a
//! planner and a planner without any steering.

use crate::Real;

/// Most control segments one steered edge may have.
pub const MAX_EDGE_SEGMENTS: usize = 512;

/// A constant control held for a number of propagator steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment<const NU: usize> {
    /// The control.
    pub u: [Real; NU],
    /// Steps of the propagator's `tau`.
    pub steps: u16,
}

/// Controls of one steered edge.
pub type Controls<const NU: usize> = heapless::Vec<Segment<NU>, MAX_EDGE_SEGMENTS>;

/// A steering function: controls that drive `from` toward `to`.
pub trait Steer<const NX: usize, const NU: usize> {
    /// Fill `out` with controls from `from` toward `to` (in steps of the
    /// problem's `tau`); `false` if no connection was found.
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut Controls<NU>) -> bool;

    /// Like [`Steer::steer`], but a steering function that produces its
    /// trajectory step by step may give up as soon as `valid` refuses a
    /// state on it (the planner would reject the edge anyway). The planner
    /// still checks every edge, continuously through every sub-step.
    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut Controls<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        let _ = valid;
        self.steer(from, to, out)
    }
}
