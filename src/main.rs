//! `trajevo-rs`: see the trajevo-cli crate.
fn main() -> std::process::ExitCode {
    trajevo_cli::main()
}
