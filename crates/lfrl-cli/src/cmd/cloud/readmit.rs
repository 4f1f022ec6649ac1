//! `lfrl cloud readmit`: lift the evolver's refusals of privates, which the next `cloud evolve`
//! then judges again as pending (with the admission settings it is given then).

use anyhow::Result;
use lfrl_cloud::{Refusal, Store};

use crate::args::Json;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print a JSON array of the refusals lifted: {sha256, reason}")))]
pub struct ReadmitArgs {
    #[arg(long, value_name = "URL", help = super::STORE_HELP)]
    store: String,
    /// The refused privates: each its sha256 (`cloud status` lists them), or the first 8 or more
    /// of its hex digits. Every one is checked before any refusal is lifted.
    #[arg(value_name = "SHA256", required_unless_present = "all", conflicts_with = "all")]
    privates: Vec<String>,
    /// Lift every refusal (but those of privates a generation fused, which are listed).
    #[arg(long)]
    all: bool,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: &ReadmitArgs) -> Result<()> {
    crate::store_input::check_lasting("--store", &args.store)?;
    // Readmitting makes no store.
    let store = Store::open(&args.store)?;
    let (lifted, kept) = if args.all {
        let readmission = store.readmit_all()?;
        (readmission.lifted, readmission.kept)
    } else {
        let privates: Vec<&str> = args.privates.iter().map(String::as_str).collect();
        (store.readmit(&privates)?, Vec::new())
    };
    if args.json.json {
        let rows: Vec<serde_json::Value> =
            lifted.iter().map(|r| serde_json::json!({ "sha256": r.sha256, "reason": r.reason })).collect();
        println!("{}", serde_json::to_string_pretty(&rows)?);
        for (refusal, why) in &kept {
            eprintln!("kept the refusal of {}: it {why}", short(refusal));
        }
        return Ok(());
    }
    for refusal in &lifted {
        println!("readmitted {} (was refused: {})", short(refusal), refusal.reason);
    }
    for (refusal, why) in &kept {
        println!("kept the refusal of {}: it {why} (refused: {})", short(refusal), refusal.reason);
    }
    let url = store.url();
    match lifted.len() {
        0 if args.all => println!("store {url}: no refusal lifted"),
        0 => {}
        n => println!("store {url}: {n} readmitted, pending again: the next `lfrl cloud evolve` judges them"),
    }
    Ok(())
}

/// The first 8 hex digits of the refused private's sha256, as `cloud status` names inputs.
fn short(refusal: &Refusal) -> &str {
    refusal.sha256.get(..8).unwrap_or(&refusal.sha256)
}
