use clap::Parser;
use tracing_subscriber::EnvFilter;

fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(
            EnvFilter::try_from_env("VOUCH_LOG").unwrap_or_else(|_| EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // colour only on a terminal: journald, a log file or a pipe get plain text
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = vouch::cli::Cli::parse();
    if let Err(e) = vouch::cli::run(cli) {
        if !e.msg.is_empty() {
            eprintln!("vouch: {}", e.msg);
        }
        std::process::exit(e.code);
    }
}
