//! The `rtg-monitor` command line (also `rtg-demo monitor ...` in tests).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Subcommand};
use net::ZenohArgs;
use protocol::CraneId;

use crate::recording::{ChunkCompression, RecordingOptions};

/// `rtg-monitor` commands.
#[derive(Debug, Clone, Subcommand)]
pub enum Command {
    /// Record every message of the cranes (all of them without --crane)
    /// until stopped (Ctrl-C / SIGTERM) or --duration-s.
    Record {
        /// A crane to record (repeatable; default: every crane).
        #[arg(long = "crane")]
        cranes: Vec<CraneId>,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
        #[command(flatten)]
        out: OutArgs,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Watch cranes live in the terminal (one at a time; left/right to
    /// switch, q to quit).
    Live {
        /// A crane to watch (repeatable; default: every crane).
        #[arg(long = "crane")]
        cranes: Vec<CraneId>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Serve the web dashboard (a fleet overview and live charts per
    /// crane) until stopped (Ctrl-C / SIGTERM). Prints the address it
    /// listens on as JSON on stdout.
    Web {
        /// A crane to show (repeatable; default: every crane).
        #[arg(long = "crane")]
        cranes: Vec<CraneId>,
        /// The HTTP address to serve on. Loopback by default: the page
        /// shows the whole site to whoever reaches it.
        #[arg(long, default_value = "127.0.0.1:8080")]
        bind: std::net::SocketAddr,
        /// The dashboard's logins, one `user:password` per line (a file
        /// only its owner may read): the page asks for one (HTTP basic
        /// authentication). Needed to bind beyond loopback; the login goes
        /// in clear over HTTP, so reach such a dashboard through TLS (a
        /// reverse proxy) or ssh.
        #[arg(long, value_name = "FILE")]
        login_file: Option<PathBuf>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Count the cranes' messages and do nothing else, until stopped or
    /// --duration-s: the reference the monitor's cost is measured against.
    Count {
        /// A crane to count (repeatable; default: every crane).
        #[arg(long = "crane")]
        cranes: Vec<CraneId>,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Serve the cranes live to the Foxglove app (its WebSocket protocol,
    /// read-only: clients may only subscribe) until stopped or
    /// --duration-s.
    Foxglove {
        /// A crane to serve (repeatable; default: every crane).
        #[arg(long = "crane")]
        cranes: Vec<CraneId>,
        /// The WebSocket address; loopback only (the server has no login
        /// of its own: reach it through ssh). Port 0 picks a free one.
        #[arg(long, default_value = "127.0.0.1:8765")]
        bind: std::net::SocketAddr,
        /// Stop after this long, s.
        #[arg(long)]
        duration_s: Option<f64>,
        #[command(flatten)]
        zenoh: ZenohArgs,
    },
    /// Print the Foxglove / Lichtblick layout of a crane served by
    /// `foxglove` (JSON: open it with the app's Import layout); the one of
    /// crane 41 is deploy/foxglove/rtg-crane-41.json.
    FoxgloveLayout {
        /// The crane.
        #[arg(long)]
        crane: CraneId,
    },
    /// Convert a service's run record (.rtgrun) to MCAP and CSV.
    Export {
        /// The run record.
        #[arg(long)]
        record: PathBuf,
        #[command(flatten)]
        out: OutArgs,
    },
}

/// Where and how the files are written.
#[derive(Debug, Clone, Args)]
pub struct OutArgs {
    /// The output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// File name prefix.
    #[arg(long, default_value = "rtg")]
    pub prefix: String,
    /// Write only MCAP.
    #[arg(long, conflicts_with = "csv_only")]
    pub mcap_only: bool,
    /// Write only CSV.
    #[arg(long)]
    pub csv_only: bool,
    /// Start new files after this many MiB.
    #[arg(long)]
    pub rotate_mib: Option<f64>,
    /// Start new files after this many seconds.
    #[arg(long)]
    pub rotate_s: Option<f64>,
    /// How MCAP chunks are compressed.
    #[arg(long, value_enum, default_value_t = ChunkCompression::Zstd)]
    pub compression: ChunkCompression,
}

impl OutArgs {
    /// The recording options these flags ask for.
    pub fn options(&self) -> anyhow::Result<RecordingOptions> {
        let positive = |name: &str, v: Option<f64>| match v {
            Some(x) if !(x.is_finite() && x > 0.0) => {
                anyhow::bail!("--{name} {x}: must be a positive number")
            }
            _ => Ok(v),
        };
        let mut o = RecordingOptions::new(&self.out);
        o.prefix = self.prefix.clone();
        o.mcap = !self.csv_only;
        o.csv = !self.mcap_only;
        o.rotate_bytes = positive("rotate-mib", self.rotate_mib)?.map(|m| (m * 1048576.0) as u64);
        o.rotate_after = positive("rotate-s", self.rotate_s)?.map(Duration::from_secs_f64);
        o.compression = self.compression;
        Ok(o)
    }
}

/// `--duration-s` as a duration, refused unless positive.
fn positive_duration(seconds: Option<f64>) -> anyhow::Result<Option<Duration>> {
    match seconds {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            anyhow::bail!("--duration-s {s}: must be a positive number")
        }
        s => Ok(s.map(Duration::from_secs_f64)),
    }
}

/// A flag that SIGINT or SIGTERM sets.
fn stop_on_signal() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("installing the SIGINT/SIGTERM handler")?;
    Ok(stop)
}

/// Carries out a command, printing its summary as JSON on stdout.
pub fn execute(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Record {
            cranes,
            duration_s,
            out,
            zenoh,
        } => {
            let stop = stop_on_signal()?;
            let duration = positive_duration(duration_s)?;
            let watch = crate::subscribe::Watch { cranes, duration };
            let (summary, dropped) =
                crate::subscribe::record(&zenoh, &watch, out.options()?, &stop)?;
            println!(
                "{}",
                serde_json::json!({ "recording": summary, "dropped": dropped })
            );
        }
        Command::Live { cranes, zenoh } => {
            let stop = AtomicBool::new(false);
            crate::tui::run(&zenoh, &cranes, &stop)?;
        }
        Command::Web {
            cranes,
            bind,
            login_file,
            zenoh,
        } => {
            let logins = crate::web::Logins::for_bind(bind, login_file.as_deref())?;
            let stop = stop_on_signal()?;
            crate::web::serve(&zenoh, &cranes, bind, logins, &stop, |bound| {
                eprintln!("dashboard at http://{bound}/");
                println!("{}", serde_json::json!({ "listening": bound.to_string() }));
            })?;
        }
        Command::Count {
            cranes,
            duration_s,
            zenoh,
        } => {
            let stop = stop_on_signal()?;
            let watch = crate::subscribe::Watch {
                cranes,
                duration: positive_duration(duration_s)?,
            };
            let counted = crate::subscribe::count(&zenoh, &watch, &stop)?;
            println!("{}", serde_json::json!({ "counted": counted }));
        }
        Command::Foxglove {
            cranes,
            bind,
            duration_s,
            zenoh,
        } => {
            let stop = stop_on_signal()?;
            let watch = crate::subscribe::Watch {
                cranes,
                duration: positive_duration(duration_s)?,
            };
            let served = crate::foxglove::serve(&zenoh, &watch, bind, &stop, |bound| {
                eprintln!("Foxglove server at ws://{bound}");
                println!("{}", serde_json::json!({ "listening": bound.to_string() }));
            })?;
            println!("{}", serde_json::json!({ "served": served }));
        }
        Command::FoxgloveLayout { crane } => {
            println!(
                "{}",
                serde_json::to_string_pretty(&crate::layout::foxglove_layout(crane))?
            );
        }
        Command::Export { record, out } => {
            let summary = crate::export::export(&record, out.options()?)?;
            println!("{}", serde_json::to_string(&summary)?);
        }
    }
    Ok(())
}
