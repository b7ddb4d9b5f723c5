//! The executor's failure kinds are the shared vocabulary's (`trajevo-types`): they are re-exported
//! here so that `trajevo_python::{Failure, FailureKind}` keep naming them.

pub use trajevo_types::{Failure, FailureKind};
