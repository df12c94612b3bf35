//! `phic-sim`: host-side simulation of the phic controllers (see `phic-sim --help`).

fn main() -> std::process::ExitCode {
    phic_sim::cli::main()
}
