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

    /// Prints one line to stderr, whole.
    pub fn say(&self, args: Arguments<'_>) {
        write_line(&self.line(args));
    }

    /// The text of one message, with its prefix and newline.
    fn line(&self, args: Arguments<'_>) -> String {
        let mut line = format!("{}: {args}", self.prefix);
        // Longer than PIPE_BUF, a pipe may interleave it with another process's write.
        if line.len() > MAX_LINE_BYTES - 1 {
            let mut end = MAX_LINE_BYTES - 4;
            while !line.is_char_boundary(end) {
                end -= 1;
            }
            line.truncate(end);
            line.push_str("...");
        }
        line.push('\n');
        line
    }
}

/// Routes iceoryx2's own messages through `log`, so they carry the prefix and come out as one
/// whole line each (iceoryx2's default logger writes multi-line messages in pieces, which split
/// the service's log). Only the first call in a process takes effect.
pub fn route_iceoryx2_through(log: &Log) {
    if ICEORYX2_LOG.set(log.clone()).is_ok() {
        iceoryx2::prelude::set_logger(&Iceoryx2ToLog);
    }
}

static ICEORYX2_LOG: std::sync::OnceLock<Log> = std::sync::OnceLock::new();

/// iceoryx2's origin is often a `Debug` dump of a whole builder (kilobytes); the start says enough.
const MAX_ORIGIN_CHARS: usize = 160;

struct Iceoryx2ToLog;

impl iceoryx2_log::Log for Iceoryx2ToLog {
    fn log(&self, level: iceoryx2_log::LogLevel, origin: Arguments, message: Arguments) {
        let Some(log) = ICEORYX2_LOG.get() else {
            return;
        };
        let one_line = |s: String| s.split_whitespace().collect::<Vec<_>>().join(" ");
        let mut origin = one_line(origin.to_string());
        if let Some((end, _)) = origin.char_indices().nth(MAX_ORIGIN_CHARS) {
            origin.truncate(end);
            origin.push_str("...");
        }
        let message = one_line(message.to_string());
        let level = format!("{level:?}").to_lowercase();
        if origin.is_empty() {
            log.say(format_args!("iceoryx2 {level}: {message}"));
        } else {
            log.say(format_args!("iceoryx2 {level}: {message} (at {origin})"));
        }
    }
}

/// POSIX guarantees at least 512 bytes for `PIPE_BUF`; Linux has 4096. A write of up to that many
/// bytes to a pipe lands whole, never interleaved with other writers'.
const MAX_LINE_BYTES: usize = 4096;

/// One `write` of the whole line. `eprintln!` writes its pieces separately (stderr is
/// unbuffered), so the processes of one service, sharing a terminal or journal pipe, used to
/// interleave mid-line.
fn write_line(line: &str) {
    use std::io::Write;
    let _ = std::io::stderr().lock().write_all(line.as_bytes());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_prefixed_terminated_and_bounded() {
        let log = Log {
            prefix: "phil-coproc[x] gateway[7]".into(),
        };
        assert_eq!(
            log.line(format_args!("started on {}", 3)),
            "phil-coproc[x] gateway[7]: started on 3\n"
        );
        let long = "é".repeat(5000);
        let l = log.line(format_args!("{long}"));
        assert!(
            l.len() <= MAX_LINE_BYTES && l.ends_with("...\n"),
            "{}",
            l.len()
        );
    }
}
