//! `lfrl robot keygen`: a robot's ed25519 key pair, for signed uploads (`--key`) and
//! enrollment in a store (`lfrl cloud enroll --public-key`).

use std::io::Write;
#[cfg(unix)]
use std::os::unix::fs::OpenOptionsExt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use lfrl_cloud::RobotKey;

use crate::args::Json;

#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Make a robot's ed25519 key pair: DIR/NAME.key (the secret key, PKCS#8 PEM, mode 0600:
    /// it stays on the robot and signs its uploads with --key) and DIR/NAME.pub (the public
    /// key, PEM, for `lfrl cloud enroll --public-key`). Prints the paths and the public key's
    /// fingerprint, never the secret key.
    Keygen(KeygenArgs),
}

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print one JSON object: robot, key, public_key_file, public_key")))]
struct KeygenArgs {
    /// The robot the key signs for: the name its models record (`--robot`) and the store
    /// enrolls (letters, digits, '.', '_' and '-').
    #[arg(long, value_name = "NAME", value_parser = crate::store_input::RobotName)]
    robot: String,
    /// Folder of the two files (made if missing).
    #[arg(long, value_name = "DIR", default_value = ".")]
    out_dir: PathBuf,
    /// Replace an existing NAME.key and NAME.pub (the robot then needs enrolling again with the
    /// new public key: `lfrl cloud enroll --force`).
    #[arg(long)]
    force: bool,
    #[command(flatten)]
    json: Json,
}

pub fn run(args: Args) -> Result<()> {
    match args.command {
        Command::Keygen(args) => keygen(&args),
    }
}

fn keygen(args: &KeygenArgs) -> Result<()> {
    lfrl_cloud::check_enrolled_name(&args.robot).map_err(|error| anyhow::anyhow!("--robot: {error}"))?;
    let secret_path = args.out_dir.join(format!("{}.key", args.robot));
    let public_path = args.out_dir.join(format!("{}.pub", args.robot));
    if !args.force {
        for path in [&secret_path, &public_path] {
            if std::fs::symlink_metadata(path).is_ok() {
                bail!(
                    "{} exists: --force replaces the robot's key pair (its enrollment then needs the new \
                     public key: `lfrl cloud enroll --force`)",
                    path.display()
                );
            }
        }
    }
    std::fs::create_dir_all(&args.out_dir).with_context(|| format!("--out-dir {}", args.out_dir.display()))?;
    let key = RobotKey::generate()?;
    let public_key = key.public_key();
    let secret = key.to_pem()?;
    write_secret(&secret_path, secret.as_bytes()).with_context(|| format!("cannot write {}", secret_path.display()))?;
    lfrl_sim::write_atomic(&public_path, public_key.to_pem().as_bytes())
        .with_context(|| format!("cannot write {} ({} is written)", public_path.display(), secret_path.display()))?;
    if args.json.json {
        let value = serde_json::json!({
            "robot": args.robot,
            "key": secret_path,
            "public_key_file": public_path,
            "public_key": public_key.to_hex(),
        });
        println!("{}", serde_json::to_string_pretty(&value)?);
    } else {
        println!("robot {}: secret key {} (mode 0600: keep it on the robot)", args.robot, secret_path.display());
        println!("robot {}: public key {}", args.robot, public_path.display());
        println!("public key (hex of its 32 bytes, as the store records it): {public_key}");
        println!(
            "enroll it: lfrl cloud enroll --store URL --robot {} --public-key {}",
            args.robot,
            public_path.display()
        );
    }
    Ok(())
}

/// Write the secret key whole or not at all, readable by its owner only from the start.
fn write_secret(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    lfrl_sim::write_atomic_with(path, |tmp| {
        let mut options = std::fs::OpenOptions::new();
        options.write(true).create_new(true);
        #[cfg(unix)]
        options.mode(0o600);
        options.open(tmp)?.write_all(bytes)
    })
}
