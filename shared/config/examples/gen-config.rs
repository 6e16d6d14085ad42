//! Prints the shipped device config, generated from the description of every key:
//! `cargo run -p qolo-config --example gen-config > deploy/config/qolo.toml`.

fn main() {
    print!("{}", qolo_config::Config::default_toml());
}
