//! The command's output. A closed standard output (`posekit info ssd300 |
//! head`) ends the command quietly with status 0, and a closed standard
//! error drops the message, where `println!` and `eprintln!` would panic.

use std::fmt;
use std::io::{ErrorKind, Write};

/// Writes `args` to standard output; on a closed pipe the command ends
/// with status 0 (what it wrote was all that was wanted).
pub fn stdout(args: fmt::Arguments) {
    let mut out = std::io::stdout().lock();
    if let Err(e) = out.write_fmt(args).and_then(|()| out.flush()) {
        if e.kind() == ErrorKind::BrokenPipe {
            std::process::exit(0);
        }
        stderr(format_args!("error: writing the output: {e}\n"));
        std::process::exit(1);
    }
}

/// Writes `args` to standard error, dropping it when that is closed.
pub fn stderr(args: fmt::Arguments) {
    let _ = std::io::stderr().lock().write_fmt(args);
}

/// `println!` on [`stdout`].
macro_rules! say {
    ($($arg:tt)*) => {
        $crate::out::stdout(format_args!("{}\n", format_args!($($arg)*)))
    };
}

/// `print!` on [`stdout`].
macro_rules! say_part {
    ($($arg:tt)*) => {
        $crate::out::stdout(format_args!($($arg)*))
    };
}

/// `eprintln!` on [`stderr`].
macro_rules! warn_line {
    ($($arg:tt)*) => {
        $crate::out::stderr(format_args!("{}\n", format_args!($($arg)*)))
    };
}

pub(crate) use {say, say_part, warn_line};
