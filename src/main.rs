mod cli;

fn main() -> std::process::ExitCode {
    // Before any other thread starts (see `pipeline::memory`).
    alfred_prep::pipeline::memory::set(alfred_prep::pipeline::memory::RUN);
    cli::main()
}
