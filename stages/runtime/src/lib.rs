//! The stage runtime (issue 5).
