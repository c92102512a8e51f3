//! `morphlink`: the command-line entry point.

fn main() {
    println!("morphlink {}", env!("CARGO_PKG_VERSION"));
}
