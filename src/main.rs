//! The `fluxcal` command-line program: a thin layer over the library that
//! parses arguments, reads and writes files, and prints.

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
