//! The daemon run loop.
