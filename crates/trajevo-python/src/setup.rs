//! The set-up steps of a candidate's process, as the exit codes that tell which one failed: the
//! child (`C` and `G`) exits with one, the worker reads it back. One list for both sides.

/// A set-up step that failed: an evaluator problem, not the candidate's. The codes (111–120) are
/// above what a Python program exits with on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(i32)]
pub(crate) enum SetupStep {
    /// The worker was gone (the parent-death signal could not be armed, or came).
    Parent = 111,
    /// Arranging the file descriptors.
    Fds = 113,
    /// Setting the resource limits.
    Rlimits = 114,
    /// Installing Landlock or the seccomp filter.
    Sandbox = 115,
    /// Creating the namespaces.
    Unshare = 116,
    /// Writing the user namespace's id maps.
    Map = 117,
    /// Building the filesystem view.
    View = 118,
    /// Dropping privileges.
    Privileges = 119,
    /// Forking the candidate in its PID namespace.
    Fork = 120,
}

/// The range of codes reserved for set-up steps (those without a step of their own are "set-up").
pub(crate) const SETUP_CODES: std::ops::RangeInclusive<i32> = 111..=120;

impl SetupStep {
    pub(crate) const ALL: [SetupStep; 9] = [
        SetupStep::Parent,
        SetupStep::Fds,
        SetupStep::Rlimits,
        SetupStep::Sandbox,
        SetupStep::Unshare,
        SetupStep::Map,
        SetupStep::View,
        SetupStep::Privileges,
        SetupStep::Fork,
    ];

    pub(crate) fn code(self) -> i32 {
        self as i32
    }

    pub(crate) fn from_code(code: i32) -> Option<SetupStep> {
        SetupStep::ALL.into_iter().find(|s| s.code() == code)
    }

    /// What the step does, for the failure's message.
    pub(crate) fn describe(self) -> &'static str {
        match self {
            SetupStep::Parent => "its worker was gone",
            SetupStep::Fds => "file descriptors",
            SetupStep::Rlimits => "resource limits",
            SetupStep::Sandbox => "the sandbox (Landlock or seccomp)",
            SetupStep::Unshare => "creating namespaces",
            SetupStep::Map => "mapping its user namespace ids",
            SetupStep::View => "building its filesystem view",
            SetupStep::Privileges => "dropping privileges",
            SetupStep::Fork => "starting the candidate in its PID namespace",
        }
    }

    /// Ends the calling process with this step's code.
    ///
    /// # Safety
    /// `_exit` skips destructors and atexit handlers: meant for a forked child, where it is the only
    /// safe way out.
    pub(crate) unsafe fn exit(self) -> ! {
        // SAFETY: the caller is a forked child (see above); `_exit` is async-signal-safe.
        unsafe { libc::_exit(self.code()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_are_distinct_reserved_and_round_trip() {
        for step in SetupStep::ALL {
            assert!(SETUP_CODES.contains(&step.code()), "{step:?}");
            assert_eq!(SetupStep::from_code(step.code()), Some(step));
        }
        assert_eq!(SetupStep::from_code(112), None);
        assert_eq!(SetupStep::from_code(0), None);
    }
}
