//! `lfrl download`

use std::path::PathBuf;

use anyhow::Result;
use lfrl_cloud::{Generation, Store, Wording};

use crate::args::{Json, ModelOut};

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: store, generation, key, sha256, out")))]
pub struct Args {
    /// The store: a folder, file:///path, or s3://bucket/prefix (with AWS_ACCESS_KEY_ID,
    /// AWS_SECRET_ACCESS_KEY, AWS_REGION, AWS_ENDPOINT_URL, AWS_ALLOW_HTTP). Each store
    /// operation gives up after 15 s.
    #[arg(long, value_name = "URL")]
    store: String,
    /// Which shared model: `latest` or a generation number (1 is 1G).
    #[arg(long, value_name = "N|latest", default_value = "latest", value_parser = lfrl_cloud::parse_generation)]
    generation: Generation,
    #[command(flatten)]
    out: ModelOut,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// A download with its output checked and the store opened.
struct Job {
    store: Store,
    generation: Generation,
    out: PathBuf,
    json: bool,
}

fn job(args: &Args) -> Result<Job> {
    crate::output::check_replaceable("--out", &args.out.out, args.out.force, &[])?;
    crate::store_input::check_lasting("--store", &args.store)?;
    let store = Store::open(&args.store)?;
    Ok(Job { store, generation: args.generation, out: args.out.out.clone(), json: args.json.json })
}

impl Job {
    /// Read the generation (checked: it loads and is that generation's shared model) and write
    /// its bytes as stored, atomically.
    fn run(self) -> Result<()> {
        let fetched = lfrl_cloud::download_generation(&self.store, self.generation, Wording::CLI)?;
        crate::output::write_atomic(&self.out, &fetched.bytes)?;
        let sha256 = fetched.model.tensor_sha256();
        if self.json {
            let value = serde_json::json!({
                "store": self.store.url(),
                "generation": fetched.generation,
                "key": fetched.key.to_string(),
                "sha256": sha256,
                "out": self.out.display().to_string(),
            });
            println!("{}", serde_json::to_string_pretty(&value)?);
        } else {
            println!("{}G: {} (sha256 {sha256}) -> {}", fetched.generation, fetched.key, self.out.display());
        }
        Ok(())
    }
}
