//! `lfrl upload`

use std::path::PathBuf;

use anyhow::{Result, bail};
use lfrl_cloud::Store;
use lfrl_rl::{MAX_MODEL_FILE_BYTES, ModelFile};

use crate::args::Json;
use crate::store_input::UploadRecord;

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: store, uploads (file, key, sha256, new, robot)")))]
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
    #[command(flatten)]
    json: Json,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// A model to upload, read and checked, with the bytes to store.
struct Upload {
    file: PathBuf,
    model: ModelFile,
    bytes: Vec<u8>,
}

/// Uploads with every model read and checked against each other and the store.
struct Job {
    /// `--store`.
    url: String,
    /// The store, opened; `None` for a local folder that does not exist yet.
    store: Option<Store>,
    uploads: Vec<Upload>,
    json: bool,
}

/// `lfrl upload`'s arguments as a [`Job`]: every file is read and checked, and the store
/// opened, before anything is written.
fn job(args: &Args) -> Result<Job> {
    let mut uploads = Vec::new();
    for file in &args.models {
        uploads.push(read(file, args.robot.as_deref())?);
    }
    if let Some((first, rest)) = uploads.split_first() {
        for other in rest {
            if let Err(error) = other.model.check_compatible(&first.model.meta.obs, &first.model.meta.actions) {
                bail!(
                    "{} and {} have different observations or actions ({error}); a store holds models of one kind",
                    first.file.display(),
                    other.file.display()
                );
            }
        }
    }
    crate::store_input::check_lasting("--store", &args.store)?;
    let store = match Store::open(&args.store) {
        Ok(store) => {
            for upload in &uploads {
                store.check_private(&upload.model).map_err(|error| refused(&upload.file, error))?;
            }
            Some(store)
        }
        // A folder still to be made: an empty store, nothing to check against.
        Err(lfrl_cloud::Error::NoStore { .. }) => None,
        Err(error) => return Err(error.into()),
    };
    Ok(Job { url: args.store.clone(), store, uploads, json: args.json.json })
}

/// Read a model file and check it can be uploaded: it loads (every value finite), is not a
/// shared model; with `robot`, the bytes are the model with the robot in its lineage.
fn read(file: &std::path::Path, robot: Option<&str>) -> Result<Upload> {
    let name = file.display();
    let bytes = lfrl_sim::read_capped(file, MAX_MODEL_FILE_BYTES, "a model file")
        .map_err(|error| anyhow::anyhow!("cannot upload {name}: {error}"))?;
    let mut model = ModelFile::from_bytes(&bytes).map_err(|error| match error {
        lfrl_rl::Error::Model { reason, .. } => {
            anyhow::anyhow!("cannot upload {name}: not a valid model file: {reason}")
        }
        other => anyhow::anyhow!("cannot upload {name}: {other}"),
    })?;
    if lfrl_cloud::is_shared(&model) {
        bail!("cannot upload {name}: it is a shared model (kind = shared); upload is for private models");
    }
    let bytes = match robot {
        Some(robot) => {
            crate::store_input::set_robot(&mut model, robot, &name.to_string())?;
            model.to_bytes()?
        }
        None => bytes,
    };
    Ok(Upload { file: file.to_path_buf(), model, bytes })
}

/// A store's refusal of a file, naming the file.
fn refused(file: &std::path::Path, error: lfrl_cloud::Error) -> anyhow::Error {
    match error {
        lfrl_cloud::Error::Refused(reason) => anyhow::anyhow!("cannot upload {}: {reason}", file.display()),
        other => other.into(),
    }
}

impl Job {
    fn run(self) -> Result<()> {
        let store = match self.store {
            Some(store) => store,
            None => Store::open_or_create(&self.url)?,
        };
        let mut records = Vec::new();
        for upload in &self.uploads {
            let outcome = store.upload_private(&upload.bytes).map_err(|error| refused(&upload.file, error))?;
            let record = UploadRecord::new(&upload.file, &upload.model, outcome);
            if !self.json {
                println!("{}", record.line());
            }
            records.push(record);
        }
        if self.json {
            let value = serde_json::json!({ "store": store.url(), "uploads": records });
            println!("{}", serde_json::to_string_pretty(&value)?);
        }
        Ok(())
    }
}
