//! `renderloc localize` (not implemented yet).

#[derive(clap::Args)]
pub struct Args {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    rest: Vec<String>,
}

pub fn run(_a: Args) -> renderloc::Result<()> {
    Err(renderloc::Error::Unsupported("localize is not implemented yet".into()))
}
