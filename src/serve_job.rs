//! The serve job (`silo serve`): the controller as a TCP service for a rig, newline-delimited
//! JSON (the protocol is `silo_control::serve`'s). It prints `listen = ADDR` (the address bound,
//! so that port 0 can be used) and `timeout_s = T`, then serves until it is stopped (Ctrl-C ends it
//! cleanly, printing `stopped = ctrl-c`), logging each session's start and end on stderr.

use std::io::Write;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use silo_control::{ServeOptions, Server};

/// Serves on `listen` (e.g. `127.0.0.1:7000`) with a reading timeout of `timeout_s` \[s\].
pub fn run(listen: &str, timeout_s: f64) -> Result<()> {
    if !(timeout_s.is_finite() && timeout_s > 0.0) {
        bail!("invalid --timeout-s = {timeout_s}: must be a finite time > 0 [s]");
    }
    let options = ServeOptions {
        timeout: Duration::from_secs_f64(timeout_s),
        log: true,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("cannot start the tokio runtime")?;
    runtime.block_on(async {
        let server = Server::bind(listen, options)
            .await
            .with_context(|| format!("cannot listen on {listen}"))?;
        // the handler is in place before the address is printed, so a client that reads it may
        // signal at once
        let mut interrupt = interrupt()?;
        println!("listen = {}", server.local_addr()?);
        println!("timeout_s = {timeout_s}");
        std::io::stdout().flush()?;
        // Ctrl-C (SIGINT) stops the service: it says so and exits cleanly, dropping the
        // sessions (their rigs see the connection close)
        tokio::select! {
            served = server.run() => served?,
            () = interrupt.wait() => {
                eprintln!("silo serve: stopped by Ctrl-C");
                println!("stopped = ctrl-c");
            }
        }
        Ok(())
    })
}

/// Ctrl-C (SIGINT), listened for from the moment it is made.
struct Interrupt {
    #[cfg(unix)]
    signal: tokio::signal::unix::Signal,
}

fn interrupt() -> Result<Interrupt> {
    Ok(Interrupt {
        #[cfg(unix)]
        signal: tokio::signal::unix::signal(tokio::signal::unix::SignalKind::interrupt())
            .context("cannot listen for Ctrl-C")?,
    })
}

impl Interrupt {
    async fn wait(&mut self) {
        #[cfg(unix)]
        self.signal.recv().await;
        #[cfg(not(unix))]
        let _ = tokio::signal::ctrl_c().await;
    }
}
