//! `skyrelay download`: save the mission the vehicle holds as a QGC WPL 110 file.
//!
//! Exit codes as `skyrelay upload`: 0 success, 1 bad input, 2 no link or vehicle, 3 the
//! download failed.

use super::upload::{LinkArgs, EXIT_MISSION};
use skyrelay::mavlink::mission;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Where to write the mission (QGC WPL 110).
    #[arg(long, value_name = "FILE.waypoints")]
    pub out: PathBuf,
    #[command(flatten)]
    pub link: LinkArgs,
}

#[derive(serde::Serialize)]
struct JsonReport {
    ok: bool,
    items: usize,
    opaque_id: u32,
    retries: u32,
    seconds: f64,
    out: String,
    error: Option<String>,
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let cfg = args.link.upload_config()?;
    let rt = super::upload::runtime()?;
    rt.block_on(async move {
        let (link, target) = match args.link.open().await {
            Ok(x) => x,
            Err((code, e)) => {
                eprintln!("skyrelay: error: {e:#}");
                return Ok(ExitCode::from(code));
            }
        };
        let t0 = std::time::Instant::now();
        match mission::download_full(&link, &cfg).await {
            Ok(d) => {
                skyrelay::mission::wpl::write_file(&args.out, &d.items)?;
                let seconds = t0.elapsed().as_secs_f64();
                if args.link.json {
                    let j = JsonReport {
                        ok: true,
                        items: d.items.len(),
                        opaque_id: d.opaque_id,
                        retries: d.resends,
                        seconds,
                        out: args.out.display().to_string(),
                        error: None,
                    };
                    println!("{}", serde_json::to_string(&j)?);
                } else {
                    println!(
                        "downloaded {} items from {}:{} in {seconds:.2} s, {} retries, to {}",
                        d.items.len(),
                        target.system,
                        target.component,
                        d.resends,
                        args.out.display()
                    );
                }
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => {
                if args.link.json {
                    let j = JsonReport {
                        ok: false,
                        items: 0,
                        opaque_id: 0,
                        retries: 0,
                        seconds: t0.elapsed().as_secs_f64(),
                        out: args.out.display().to_string(),
                        error: Some(e.to_string()),
                    };
                    println!("{}", serde_json::to_string(&j)?);
                }
                eprintln!("skyrelay: download failed: {e}");
                Ok(ExitCode::from(EXIT_MISSION))
            }
        }
    })
}
