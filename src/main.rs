fn main() -> std::process::ExitCode {
    alfred_prep::cli::main()
}
