//! `evhandfit`: the command-line front end (one file per subcommand in `src/cli/`).

mod cli;

fn main() -> std::process::ExitCode {
    cli::main()
}
