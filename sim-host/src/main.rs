//! `phic-sim`: host-side simulation of the phic controllers.
//!
//! Not implemented yet: this binary only says so and exits with an error.

fn main() {
    eprintln!("phic-sim: the simulator is not implemented yet");
    std::process::exit(2);
}
