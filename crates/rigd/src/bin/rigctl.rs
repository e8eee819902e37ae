//! `rigctl`: the control command of the capture daemon.
use anyhow::Context;
use clap::Parser;
use rigd::control::Client;
use rigd::protocol::{Request, Response};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(about = "Control the capture daemon rigd over its socket")]
struct Args {
    /// The daemon's control socket.
    #[arg(long, env = "RIGD_SOCKET", default_value = "/run/rigd/rigd.sock")]
    socket: PathBuf,
    /// Print the daemon's JSON response instead of text.
    #[arg(long)]
    json: bool,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(clap::Subcommand)]
enum Cmd {
    /// Progress, camera-clock ETA, current side/patch/pattern, last error,
    /// camera health and workers.
    Status,
    /// Follow progress until the capture and its workers are done (a
    /// progress bar on a terminal, a line every few seconds otherwise).
    Watch {
        /// Seconds between updates when not on a terminal.
        #[arg(long, default_value_t = 10.0)]
        interval: f64,
    },
    /// Start the capture.
    Start,
    /// Pause after the current photograph.
    Pause,
    /// Resume a paused capture.
    Resume,
    /// Abort the capture (photographs taken stay on disk).
    Abort,
    /// Confirm that the monitor now stands at SIDE (top, left, back, right).
    ConfirmSide {
        /// The side the monitor was moved to.
        side: hemi::Side,
    },
    /// Run a side's merge and fit workers again.
    RerunWorker {
        /// The side.
        side: hemi::Side,
    },
    /// Simulated lab only: move the simulated monitor to SIDE (what the
    /// operator's hands do before confirm-side).
    SimMoveMonitor {
        /// Where to put the monitor.
        side: hemi::Side,
    },
    /// The daemon's last log lines.
    Logs {
        /// How many.
        #[arg(default_value_t = 50)]
        n: usize,
    },
}

fn main() -> anyhow::Result<()> {
    // Behave like other command-line tools when piped into `head` or `grep -q`:
    // a closed pipe ends the program quietly instead of a panic.
    // SAFETY: restoring the default disposition of SIGPIPE before any thread starts.
    unsafe {
        let _ = nix::sys::signal::signal(
            nix::sys::signal::Signal::SIGPIPE,
            nix::sys::signal::SigHandler::SigDfl,
        );
    }
    let args = Args::parse();
    let mut client = Client::connect(&args.socket)?;
    let req = match &args.cmd {
        Cmd::Status | Cmd::Watch { .. } => Request::Status,
        Cmd::Start => Request::Start,
        Cmd::Pause => Request::Pause,
        Cmd::Resume => Request::Resume,
        Cmd::Abort => Request::Abort,
        Cmd::ConfirmSide { side } => Request::ConfirmSide { side: *side },
        Cmd::RerunWorker { side } => Request::RerunWorker { side: *side },
        Cmd::SimMoveMonitor { side } => Request::SimMoveMonitor { side: *side },
        Cmd::Logs { n } => Request::Logs { n: *n },
    };
    if let Cmd::Watch { interval } = args.cmd {
        return watch(&mut client, interval, args.json);
    }
    let resp = client.request(&req)?;
    print_response(&args.cmd, &resp, args.json)?;
    if !resp.ok {
        std::process::exit(2);
    }
    Ok(())
}

fn print_response(cmd: &Cmd, resp: &Response, json: bool) -> anyhow::Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(resp)?);
        return Ok(());
    }
    if let Some(err) = &resp.error {
        eprintln!("rigctl: {err}");
        return Ok(());
    }
    match cmd {
        Cmd::Logs { .. } => {
            for line in resp.logs.iter().flatten() {
                println!("{line}");
            }
        }
        Cmd::Status => {
            let status = resp.status.as_ref().context("the daemon sent no status")?;
            if std::io::stdout().is_terminal() {
                let bar = progress_bar(status.engine.photographs_total);
                bar.set_position(status.engine.photographs_done);
                bar.set_message(status.phase());
                bar.abandon();
            }
            print!("{}", status.report());
        }
        _ => {
            if let Some(m) = &resp.message {
                println!("{m}");
            }
            if let Some(status) = &resp.status {
                println!("{}", status.summary());
                if let Some(a) = &status.operator_action {
                    println!("next: {a}");
                }
            }
        }
    }
    Ok(())
}

fn progress_bar(total: u64) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40.cyan/blue} {pos}/{len} photographs {percent}% {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar
}

fn watch(client: &mut Client, interval: f64, json: bool) -> anyhow::Result<()> {
    let tty = std::io::stdout().is_terminal() && !json;
    let bar = tty.then(|| progress_bar(0));
    let period = if tty {
        Duration::from_millis(250)
    } else {
        Duration::from_secs_f64(interval.max(0.1))
    };
    loop {
        let resp = client.request(&Request::Status)?;
        let status = resp.status.context("the daemon sent no status")?;
        if let Some(bar) = &bar {
            bar.set_length(status.engine.photographs_total);
            bar.set_position(status.engine.photographs_done);
            let mut msg = format!(
                "{} | ETA {} camera time",
                status.phase(),
                rigd::status::format_duration(status.engine.camera_remaining_s)
            );
            if let Some(a) = &status.operator_action {
                msg += &format!(" | {a}");
            }
            bar.set_message(msg);
        } else if json {
            println!("{}", serde_json::to_string(&status)?);
        } else {
            println!("{}", status.summary());
        }
        if status.all_done() {
            if let Some(bar) = &bar {
                bar.finish();
            }
            print!("{}", status.report());
            return Ok(());
        }
        std::thread::sleep(period);
    }
}
