//! `lfrl upload`

use std::path::PathBuf;

use anyhow::Result;
use lfrl_cloud::{PrivateUpload, UploadPlan, Wording};

use crate::args::Json;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: store, uploads (file, key, sha256, new, robot, signed_by)")))]
pub struct Args {
    /// Private models to upload (from `lfrl train`). All are checked before any is written.
    #[arg(required = true, value_name = "MODEL.st")]
    models: Vec<PathBuf>,
    /// The store: a folder (created if missing), file:///path, or s3://bucket/prefix (with
    /// AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION, AWS_ENDPOINT_URL, AWS_ALLOW_HTTP).
    /// Each store operation gives up after 15 s.
    #[arg(long, value_name = "URL")]
    store: String,
    /// Record this robot in the uploaded models' lineage (their keys do not change).
    #[arg(long, value_name = "NAME", value_parser = crate::store_input::RobotName)]
    robot: Option<String>,
    /// Sign the uploads with this robot's secret key (the NAME.key of `lfrl robot keygen`), for
    /// the robot --robot names (else the one the models record). A store that enrolls robots
    /// takes only uploads signed by the robot's enrolled key.
    #[arg(long, value_name = "FILE")]
    key: Option<PathBuf>,
    #[command(flatten)]
    json: Json,
}

/// Every file read and checked, against each other and the store, before anything is written
/// (`lfrl_cloud::plan_upload`, the code `lfrl.upload` runs too); then the uploads, one line
/// each, or one JSON object.
pub fn run(args: Args) -> Result<()> {
    let plan = plan(&args)?;
    let json = args.json.json;
    let (url, records) = plan.run(|record| {
        if !json {
            println!("{}", record.line());
        }
    })?;
    if json {
        let value = serde_json::json!({ "store": url, "uploads": records });
        println!("{}", serde_json::to_string_pretty(&value)?);
    }
    Ok(())
}

fn plan(args: &Args) -> Result<UploadPlan> {
    let key = args.key.as_deref().map(|file| crate::store_input::read_key("--key", file)).transpose()?;
    let mut uploads = Vec::new();
    for file in &args.models {
        uploads.push(PrivateUpload::read(file, args.robot.as_deref(), Wording::CLI)?);
    }
    Ok(lfrl_cloud::plan_upload_signed(&args.store, uploads, key, Wording::CLI)?)
}
