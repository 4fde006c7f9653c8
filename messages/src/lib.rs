//! Wire types between the stages (issue 5).
