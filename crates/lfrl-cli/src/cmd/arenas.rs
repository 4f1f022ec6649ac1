//! `lfrl arenas`

use std::path::PathBuf;

use anyhow::{Context, Result};
use lfrl_sim::{ArenaSpec, SimConfig};

use crate::args::Json;
use lfrl_render::ArenaPicture;

use crate::plot::{self, Format};

#[derive(clap::Args)]
#[command(mut_arg("json", |arg| arg.help("Print the list as JSON").conflicts_with_all(["show", "render"])))]
pub struct Args {
    /// Print this arena as TOML instead of the list: a built-in's own file, with its comments;
    /// a TOML file as parsed, with every default written out.
    #[arg(long, value_name = "ARENA")]
    show: Option<String>,
    #[command(flatten)]
    json: Json,
    /// Draw this arena (a built-in's name or a TOML file) from above into `--out`: walls,
    /// obstacles, moving obstacles and their paths, start pose, goals, laser reach, scale bar.
    #[arg(long, value_name = "ARENA", conflicts_with = "show", requires = "out")]
    render: Option<String>,
    /// The picture `--render` writes: FILE.png or FILE.svg.
    #[arg(long, value_name = "FILE", requires = "render")]
    out: Option<PathBuf>,
}

pub fn run(args: Args) -> Result<()> {
    job(&args)?.run()
}

/// What `lfrl arenas` prints.
enum Job {
    /// `--show`: the arena's TOML text.
    Show(String),
    /// The list of the built-in arenas, as a table or JSON.
    List { json: bool },
    /// `--render`: the arena's picture, in memory, and where it goes.
    Render { bytes: Vec<u8>, out: PathBuf },
}

/// `lfrl arenas`'s flags as a [`Job`]: a `--show` arena is read and checked.
fn job(args: &Args) -> Result<Job> {
    if let Some(name) = &args.render {
        let out = args.out.clone().expect("clap requires --out with --render");
        let format = Format::from_path("--out", &out)?;
        crate::output::check_writable("--out", &out)?;
        let arena = crate::inputs::load_arena(name)?;
        let picture =
            ArenaPicture { arena: &arena, laser_range: f64::from(SimConfig::default().laser_range), frame: None };
        let bytes = plot::render(&picture, format).with_context(|| format!("cannot draw arena {}", arena.name))?;
        return Ok(Job::Render { bytes, out });
    }
    Ok(match &args.show {
        Some(name) => Job::Show(match ArenaSpec::builtin_source(name) {
            Some(source) => as_a_new_arena(source, name),
            None => crate::inputs::load_arena(name)?.to_toml_string(),
        }),
        None => Job::List { json: args.json.json },
    })
}

impl Job {
    fn run(self) -> Result<()> {
        let json = match self {
            Job::Show(toml) => {
                print!("{toml}");
                return Ok(());
            }
            Job::List { json } => json,
            Job::Render { bytes, out } => {
                crate::output::write_atomic(&out, &bytes)?;
                println!("wrote {} ({} bytes)", out.display(), bytes.len());
                return Ok(());
            }
        };
        let arenas: Vec<ArenaSpec> =
            ArenaSpec::builtin_names().iter().map(|n| ArenaSpec::builtin(n).expect("built-in arena parses")).collect();
        if json {
            let list: Vec<_> = arenas
                .iter()
                .map(|a| {
                    serde_json::json!({
                        "name": a.name, "description": a.description,
                        "step_limit": a.step_limit, "score_requirement": a.score_requirement,
                    })
                })
                .collect();
            println!("{}", serde_json::to_string_pretty(&list)?);
            return Ok(());
        }
        println!("{:<7} {:>6} {:>11}  description", "name", "steps", "requirement");
        for a in &arenas {
            let req = a.score_requirement.map_or("-".to_string(), |r| format!("{r:.0}"));
            println!("{:<7} {:>6} {:>11}  {}", a.name, a.step_limit, req, summary(&a.description));
        }
        println!(
            "\nUse `lfrl arenas --show NAME` for the full definition; any such TOML file works as --env FILE.toml."
        );
        Ok(())
    }
}

/// The first sentence of a description, at most 90 characters.
fn summary(description: &str) -> String {
    let first = description.split(". ").next().unwrap_or(description);
    if first.chars().count() <= 90 {
        return first.to_string();
    }
    let cut: String = first.chars().take(89).collect();
    format!("{cut}…")
}

/// A built-in arena's file as the start of a new one: named `<name>-custom` (a name nothing
/// built in has, so a model trained on the edited file is not called `name`), its score
/// requirement marked as the built-in's.
fn as_a_new_arena(source: &str, name: &str) -> String {
    let mut out = String::with_capacity(source.len() + 200);
    for line in source.lines() {
        if line.trim_start().starts_with("name = ") {
            out.push_str(&format!("# A copy of the built-in arena {name}: rename it after your arena.\n"));
            out.push_str(&format!("name = \"{name}-custom\"\n"));
        } else if line.trim_start().starts_with("score_requirement = ") {
            out.push_str(&format!(
                "# Inherited from {name}: measured for the built-in arena; measure your own for an edited one.\n"
            ));
            out.push_str(line);
            out.push('\n');
        } else {
            out.push_str(line);
            out.push('\n');
        }
    }
    out
}
