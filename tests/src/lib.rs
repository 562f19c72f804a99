//! Harness for the vcan integration tests (not yet implemented: see issue 6).
