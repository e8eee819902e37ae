//! The operator as the engine sees it: who moves the monitor and aims the
//! camera, and whether a request was done at once. Below both the engine
//! and the backends (which build the simulated operator).

use crate::run_state::OperatorRequest;

/// Whether the operator did it at once.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OperatorReply {
    /// Done now.
    Done,
    /// Will be confirmed through the [`Control`](crate::engine::Control) handle.
    Pending,
}

/// Who moves the monitor and aims the camera.
pub trait Operator: Send {
    /// Asks for `request`.
    fn request(&mut self, request: &OperatorRequest) -> OperatorReply;
}
