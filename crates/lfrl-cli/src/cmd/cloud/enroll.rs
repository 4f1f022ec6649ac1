//! `lfrl cloud enroll`: record a robot's public key in a store, which from then on fuses only
//! privates signed by its robots.

use std::path::PathBuf;

use anyhow::{Context, Result};
use lfrl_cloud::{EnrollOutcome, Key, PublicKey, Store};

use crate::args::Json;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: store, robot, key, public_key, outcome, previous_public_key")))]
pub struct EnrollArgs {
    #[arg(long, value_name = "URL", help = super::STORE_HELP)]
    store: String,
    /// The robot: the name its models record (`--robot`); letters, digits, '.', '_' and '-'.
    #[arg(long, value_name = "NAME", value_parser = crate::store_input::RobotName)]
    robot: String,
    /// The robot's public key, the NAME.pub of `lfrl robot keygen` (PEM; never its secret key).
    #[arg(long, value_name = "FILE")]
    public_key: PathBuf,
    /// Replace the key of a robot enrolled with another one (its privates signed with the old
    /// key that are still pending are then refused).
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: &EnrollArgs) -> Result<()> {
    lfrl_cloud::check_enrolled_name(&args.robot).map_err(|error| anyhow::anyhow!("--robot: {error}"))?;
    let public_key = PublicKey::read(&args.public_key).context("--public-key")?;
    crate::store_input::check_lasting("--store", &args.store)?;
    let store = match Store::open(&args.store) {
        Ok(store) => store,
        Err(lfrl_cloud::Error::NoStore { path }) => anyhow::bail!(
            "no store at {path}: make it with `lfrl cloud init --store {path}` (which fixes its models' spec), then enroll its robots"
        ),
        Err(error) => return Err(error.into()),
    };
    let outcome = store.enroll(&args.robot, &public_key, args.force)?;
    let key = Key::enrollment(&args.robot)?;
    if args.json.json {
        let (word, previous) = match &outcome {
            EnrollOutcome::Enrolled => ("enrolled", None),
            EnrollOutcome::AlreadyEnrolled => ("already enrolled", None),
            EnrollOutcome::Replaced { previous } => ("replaced", Some(previous.to_hex())),
        };
        let value = serde_json::json!({
            "store": store.url(),
            "robot": args.robot,
            "key": key.as_str(),
            "public_key": public_key.to_hex(),
            "outcome": word,
            "previous_public_key": previous,
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
        return Ok(());
    }
    let (url, robot) = (store.url(), &args.robot);
    match outcome {
        EnrollOutcome::Enrolled => {
            println!("store {url}: robot {robot} enrolled ({key}), public key {public_key}");
        }
        EnrollOutcome::AlreadyEnrolled => {
            println!("store {url}: robot {robot} is enrolled with this key already ({key}): nothing written");
        }
        EnrollOutcome::Replaced { previous } => {
            println!("store {url}: robot {robot} enrolled again ({key}), public key {public_key} (was {previous})");
        }
    }
    let robots = store.enrolled_robots()?;
    let names: Vec<&str> = robots.iter().map(|r| r.robot.as_str()).collect();
    println!("store {url}: {} enrolled ({}): only their signed privates are fused", names.len(), names.join(", "));
    Ok(())
}
