//! The `renderloc` command-line tool. Each subcommand lives in `src/cli/<name>.rs`.
mod cli;

fn main() {
    std::process::exit(cli::main());
}
