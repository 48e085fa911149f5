//! The preamble every binary's `main` shares (feature `cli`): logging to
//! stderr filtered by `RUST_LOG` (default `warn`), the async runtime, and
//! an error turned into `<binary>: <error and its causes>` with exit code 2.

use std::fmt::Display;
use std::future::Future;
use std::process::ExitCode;

/// Starts logging to stderr, filtered by `RUST_LOG` (`warn` when unset or
/// unreadable).
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// The exit code of a command's result: success, or the error printed as
/// `<name>: <error>` (with `anyhow`'s causes, `{:#}`) and code 2.
pub fn exit_code<E: Display>(name: &str, result: Result<(), E>) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("{name}: {err:#}");
            ExitCode::from(2)
        }
    }
}

/// Runs `main` on a multi-threaded tokio runtime; its result, or a runtime
/// that cannot start, as [`exit_code`] says.
pub fn run_async<E: Display>(name: &str, main: impl Future<Output = Result<(), E>>) -> ExitCode {
    match tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
    {
        Ok(runtime) => exit_code(name, runtime.block_on(main)),
        Err(err) => {
            eprintln!("{name}: cannot start the async runtime: {err}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_exit_with_code_two_and_success_with_zero() {
        assert_eq!(exit_code::<String>("x", Ok(())), ExitCode::SUCCESS);
        assert_eq!(exit_code("x", Err("broken")), ExitCode::from(2));
        assert_eq!(
            run_async("x", async { Err::<(), _>("in the runtime") }),
            ExitCode::from(2)
        );
        assert_eq!(
            run_async("x", async { Ok::<(), String>(()) }),
            ExitCode::SUCCESS
        );
    }
}
