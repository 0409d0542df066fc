//! One-line status messages on stderr, prefixed with instance, role and pid.
//!
//! Several instances and processes share a terminal or journal; the prefix says who spoke.

use std::fmt::Arguments;

/// The prefix of this process's messages.
#[derive(Clone, Debug)]
pub struct Log {
    prefix: String,
}

impl Log {
    pub fn new(instance: &str, role: &str) -> Self {
        Self {
            prefix: format!("phil-coproc[{instance}] {role}[{}]", std::process::id()),
        }
    }

    /// Prints one line to stderr.
    pub fn say(&self, args: Arguments<'_>) {
        eprintln!("{}: {args}", self.prefix);
    }
}
