//! The CLI's standard output. A reader that goes away early (`hrl --json env list | head`)
//! ends the program quietly with exit code 0, as Unix tools do, instead of the panic that
//! `println!` turns a closed pipe into.

use std::io::Write as _;

/// Writes one line to stdout.
pub fn line(args: std::fmt::Arguments<'_>) {
    write(args, true);
}

/// Writes text to stdout as it is.
pub fn text(args: std::fmt::Arguments<'_>) {
    write(args, false);
}

fn write(args: std::fmt::Arguments<'_>, newline: bool) {
    let mut out = std::io::stdout().lock();
    let written = out
        .write_fmt(args)
        .and_then(|()| {
            if newline {
                out.write_all(b"\n")
            } else {
                Ok(())
            }
        })
        .and_then(|()| out.flush());
    match written {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => std::process::exit(0),
        Err(e) => {
            eprintln!("error: cannot write to standard output: {e}");
            std::process::exit(1);
        }
    }
}

/// `println!` for the CLI: see [`line()`].
macro_rules! outln {
    () => {
        $crate::output::line(format_args!(""))
    };
    ($($arg:tt)*) => {
        $crate::output::line(format_args!($($arg)*))
    };
}

/// `print!` for the CLI: see [`text`].
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::text(format_args!($($arg)*))
    };
}
