//! End-to-end tests of the pictures: `lfrl arenas --render` for every built-in arena, as PNG
//! and SVG, and the plots the experiments write.

use std::path::Path;

use crate::util::{fails, ok};

/// Width and height of a PNG file, after decoding every pixel of it.
pub fn decode_png(path: &Path) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap_or_else(|e| panic!("{} is not a PNG: {e}", path.display()));
    let mut pixels = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut pixels).unwrap_or_else(|e| panic!("{} does not decode: {e}", path.display()));
    // Not a blank picture: at least two colours.
    let data = &pixels[..frame.buffer_size()];
    let first = &data[..3];
    assert!(data.chunks(3).any(|px| px != first), "{} is one flat colour", path.display());
    (frame.width, frame.height)
}

/// The built-in arenas' names, from `lfrl arenas --json`.
fn builtin_arenas(dir: &Path) -> Vec<String> {
    let list: serde_json::Value = serde_json::from_str(&ok(&["arenas", "--json"], dir)).unwrap();
    list.as_array().unwrap().iter().map(|a| a["name"].as_str().unwrap().to_string()).collect()
}

#[test]
fn every_builtin_arena_renders_as_png_and_svg() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let names = builtin_arenas(d);
    assert!(names.len() >= 7, "{names:?}");
    std::fs::create_dir(d.join("pics")).unwrap();
    for name in &names {
        let png = format!("pics/{name}.png");
        let out = ok(&["arenas", "--render", name, "--out", &png], d);
        assert!(out.contains(&png), "{out}");
        assert_eq!(decode_png(&d.join(&png)), (1040, 840), "{name}");

        let svg_path = format!("pics/{name}.SVG");
        ok(&["arenas", "--render", name, "--out", &svg_path], d);
        let svg = std::fs::read_to_string(d.join(&svg_path)).unwrap();
        assert!(svg.starts_with("<svg width=\"1040\" height=\"840\""), "{name}: {}", &svg[..80.min(svg.len())]);
        assert!(svg.trim_end().ends_with("</svg>"), "{name}");
        assert!(svg.matches("<polygon").count() >= 4, "{name}: walls are polygons");
        assert!(svg.contains(&format!(">\nArena {name}\n</text>")), "{name}: the title");
    }
}

#[test]
fn an_arena_file_renders_and_bad_outputs_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let toml = ok(&["arenas", "--show", "env4"], d).replace("name = \"env4-custom\"", "name = \"mine\"");
    std::fs::write(d.join("mine.toml"), toml).unwrap();
    ok(&["arenas", "--render", "mine.toml", "--out", "mine.png"], d);
    assert_eq!(decode_png(&d.join("mine.png")), (1040, 840));

    let err = fails(&["arenas", "--render", "env1", "--out", "env1.jpg"], d);
    assert!(err.contains("unknown picture format .jpg; use .png or .svg"), "{err}");
    let err = fails(&["arenas", "--render", "env1", "--out", "env1"], d);
    assert!(err.contains("no file extension"), "{err}");
    std::fs::create_dir(d.join("dir.png")).unwrap();
    let err = fails(&["arenas", "--render", "env1", "--out", "dir.png"], d);
    assert!(err.contains("is a folder"), "{err}");
    let err = fails(&["arenas", "--render", "nowhere", "--out", "x.png"], d);
    assert!(err.contains("nowhere"), "{err}");
    assert!(!d.join("x.png").exists());
}

#[test]
fn lifelong_draws_its_curves_as_a_panel_per_arena() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = ["lifelong", "--envs", "env1,env2,env3", "--seeds", "1", "--steps", "300", "--samples", "200", "-q"];
    ok(&[&args[..], &["--out", "ll"]].concat(), d);
    assert!(d.join("ll/curves.csv").is_file());
    // Three panels in rows of two (620 x 430 each) under a 100-pixel header.
    assert_eq!(decode_png(&d.join("ll/curves.png")), (1240, 960));

    ok(&["lifelong", "--envs", "env2", "--seeds", "1", "--steps", "300", "--samples", "200", "-q", "--out", "one"], d);
    // One panel spans the width.
    assert_eq!(decode_png(&d.join("one/curves.png")), (1240, 530));
}

#[test]
fn reproduce_transfer_draws_the_three_approaches() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = ["reproduce", "transfer", "--env", "test1", "--envs", "env1", "--seeds", "2", "--steps", "300"];
    ok(&[&args[..], &["--test-steps", "300", "--samples", "200", "-q", "--out", "tr"]].concat(), d);
    assert_eq!(decode_png(&d.join("tr/transfer.png")), (1240, 530));
    assert_eq!(decode_png(&d.join("tr/curves.png")), (1240, 530));
}

#[test]
fn reproduce_table1_draws_steps_to_the_requirement() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // A requirement every run meets at once, so bars are drawn, next to one no run meets.
    let easy = ok(&["arenas", "--show", "test1"], d)
        .lines()
        .map(|l| if l.starts_with("score_requirement") { "score_requirement = -100000.0" } else { l })
        .map(|l| if l.starts_with("name =") { "name = \"easy\"" } else { l })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(d.join("easy.toml"), easy).unwrap();
    let args = ["reproduce", "table1", "--envs", "env1", "--tests", "easy.toml,test2", "--seeds", "1"];
    ok(&[&args[..], &["--steps", "300", "--test-steps", "300", "--samples", "200", "-q", "--out", "t1"]].concat(), d);
    assert_eq!(decode_png(&d.join("t1/table1.png")), (1240, 640));
    assert_eq!(decode_png(&d.join("t1/curves.png")), (1240, 530));
    // The picture's bars are these: every easy run met the requirement, no test2 run did.
    let mut reader = csv::Reader::from_path(d.join("t1/table1.csv")).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(str::to_string).collect();
    let (arena, steps) = (
        header.iter().position(|h| h == "arena").unwrap(),
        header.iter().position(|h| h == "steps_to_requirement").unwrap(),
    );
    let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 6, "3 models x 2 tests");
    for row in &rows {
        assert_eq!(row[arena] == *"easy", !row[steps].is_empty(), "{row:?}");
    }
}
