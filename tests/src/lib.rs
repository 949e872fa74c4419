//! Workspace-level integration tests that spawn the real binaries.
