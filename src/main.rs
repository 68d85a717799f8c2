//! The `spectralflow` binary: see `spectralflow --help` and the README.

use clap::Parser;

fn main() {
    // Before any thread exists: an interrupted run removes its temporary outputs.
    spectralflow::util::write::cleanup_on_signal();
    spectralflow::util::alloc::keep_freed_memory();
    let cli = spectralflow::cli::Cli::parse();
    if let Err(e) = spectralflow::cli::run(cli) {
        eprintln!("error: {e}");
        std::process::exit(e.exit_code());
    }
}
