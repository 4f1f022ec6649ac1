//! The bytes of small seeded experiments, pinned: a change that alters any model file or result
//! row of these runs fails here, so results change only on purpose (then update the table below
//! from the test's output, and say why in the commit).
//!
//! Every run is `--recipe paper`: the paper's method as this project first built it, which must
//! stay bit for bit what it was (the table was made with the binary of commit 7105591, before
//! recipes existed). Each run is the paper's experiment at a tiny budget (3,000 steps a run, 1,000 fusion samples):
//! the lifelong loop with its retention evaluation, Table 1 (which runs the loop again and trains
//! the test arenas from every model) and Fig. 8's transfer (scratch, parameters, features). Wall
//! times and output paths are the only columns left out.

use std::collections::BTreeMap;
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::util::ok;

/// Columns whose values are wall-clock times or paths of this machine.
const UNPINNED_COLUMNS: [&str; 5] = ["wall_s", "wall_s_total", "wall_s_to_requirement", "seconds", "file"];

/// The SHA-256 of every pinned file of `dir`, by path relative to it: model files whole, CSV
/// files without their unpinned columns.
fn digests(dir: &Path) -> BTreeMap<String, String> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(folder) = stack.pop() {
        for entry in std::fs::read_dir(&folder).expect("read the experiment folder") {
            let path = entry.expect("folder entry").path();
            if path.is_dir() {
                stack.push(path);
                continue;
            }
            let name = path.strip_prefix(dir).expect("under dir").to_string_lossy().replace('\\', "/");
            let bytes = match path.extension().and_then(|e| e.to_str()) {
                Some("st") => std::fs::read(&path).expect("read model file"),
                Some("csv") => pinned_csv(&path),
                _ => continue,
            };
            out.insert(name, hex(&Sha256::digest(&bytes)));
        }
    }
    out
}

/// The CSV file's rows without the unpinned columns, as CSV text.
fn pinned_csv(path: &Path) -> Vec<u8> {
    let mut reader = csv::Reader::from_path(path).expect("open CSV");
    let header = reader.headers().expect("CSV header").clone();
    let keep: Vec<usize> = (0..header.len()).filter(|&i| !UNPINNED_COLUMNS.contains(&&header[i])).collect();
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.write_record(keep.iter().map(|&i| &header[i])).expect("write header");
    for record in reader.records() {
        let record = record.expect("CSV row");
        writer.write_record(keep.iter().map(|&i| &record[i])).expect("write row");
    }
    writer.into_inner().expect("CSV bytes")
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Fails with the whole table of what the run gave, ready to paste over `expected`.
fn assert_digests(what: &str, dir: &Path, expected: &[(&str, &str)]) {
    let got = digests(dir);
    let want: BTreeMap<String, String> = expected.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
    if got != want {
        let table: String = got.iter().map(|(k, v)| format!("        (\"{k}\", \"{v}\"),\n")).collect();
        let changed: Vec<&String> = got.keys().chain(want.keys()).filter(|k| got.get(*k) != want.get(*k)).collect();
        panic!("{what}: the bytes changed in {changed:?}; the run gave:\n{table}");
    }
}

const LIFELONG: &[(&str, &str)] = &[
    ("cautious.csv", "7608dd1dc7f6da4c8528e1106afa094ef031fa7ef43d1392bc77cb6ddd01babb"),
    ("curves.csv", "d5d09b4cd78f49d9147f8caacd7eeeb1d1eb2185456bd722d7c023bacc41c3d2"),
    ("fusion.csv", "7b10e1e0ea32feec9d216f61e14db4ba99a2f89f4feb8a54763704a59766ffba"),
    ("lifelong.csv", "ef7e50ce53ef5f774edcc81b70ec7d97a39b90372cfc7c195d0433050124e038"),
    ("models/generic-env1-s1.st", "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7"),
    ("models/generic-env2-s1.st", "7b974e552bc8b4e93697663a660ef6c1ebea59f58fdc7ebc93d62915bee0a8e4"),
    ("models/generic-env3-s1.st", "429c188c64f96fea27b78a5bca783947538e14c5accb2d7be7bcba945b430084"),
    ("models/generic-env4-s1.st", "ae4d39298da1a176b4a1e81e1fdf1a09f8aee53a4ddb0ad8af88accc1a995e3c"),
    ("models/private-env1-s1-r0.st", "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7"),
    ("models/private-env2-s1-r0.st", "eea5d551f4f21ebc99b2793422f43ba5de7d498f01cad8d9130be01702df39d0"),
    ("models/private-env3-s1-r0.st", "3ab316877c42a25fb2bd696695906f05ddbb608b91cec983ced7e5e22e65a97e"),
    ("models/private-env4-s1-r0.st", "638a77b3873aaa76ebd666eddbee33673b4e842edcaee849f428f63508816da3"),
    ("models/shared-1G-s1.st", "ad4616cf71e7faa0443151ef5f4ccf61149f783009199f7b05c29681459d06e2"),
    ("models/shared-2G-s1.st", "9fc7263c848de01e3083d984b6e0562f5b98caa7a0215c684458df83e155af3b"),
    ("models/shared-3G-s1.st", "554005774ae65f4ee99ee049d25f48d919aae840b409f8bdbf8703bd1afd1237"),
    ("models/shared-4G-s1.st", "3ba244e351a83e0cca5d15afcd60dbe4f96d0b7bdf0eb12ed71d85f84c77a6df"),
    ("retention.csv", "dec94fb4d703f04629a66a1c6970c02e916012ad60dc7415dc41dac103a271e3"),
    (
        "store/seed-1/privates/033d69eba208eb866f54ca6754e7b85d8f61300937362a555ab1014d2dc86f7d.st",
        "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7",
    ),
    (
        "store/seed-1/privates/38879b3576be0ce8318117dbf6e203e19ac002337a7ad6cb189ad1ff70773eab.st",
        "eea5d551f4f21ebc99b2793422f43ba5de7d498f01cad8d9130be01702df39d0",
    ),
    (
        "store/seed-1/privates/b8044d5e4568465fe530e20b95c62b5e8a8a1a2e12f55c0b1fee4d76e700eb98.st",
        "3ab316877c42a25fb2bd696695906f05ddbb608b91cec983ced7e5e22e65a97e",
    ),
    (
        "store/seed-1/privates/c2ff6068540eac7b7f5c6cad35fe7c16e26ad1239b1061994c741a42accb5011.st",
        "638a77b3873aaa76ebd666eddbee33673b4e842edcaee849f428f63508816da3",
    ),
    ("store/seed-1/shared/000001.st", "ad4616cf71e7faa0443151ef5f4ccf61149f783009199f7b05c29681459d06e2"),
    ("store/seed-1/shared/000002.st", "9fc7263c848de01e3083d984b6e0562f5b98caa7a0215c684458df83e155af3b"),
    ("store/seed-1/shared/000003.st", "554005774ae65f4ee99ee049d25f48d919aae840b409f8bdbf8703bd1afd1237"),
    ("store/seed-1/shared/000004.st", "3ba244e351a83e0cca5d15afcd60dbe4f96d0b7bdf0eb12ed71d85f84c77a6df"),
];

const TABLE1: &[(&str, &str)] = &[
    ("curves-tests.csv", "0a5685fc84524fc9e64b810cf1784bf2037b854938ba11cc9468206ea3bc1a5a"),
    ("curves.csv", "d5d09b4cd78f49d9147f8caacd7eeeb1d1eb2185456bd722d7c023bacc41c3d2"),
    ("fusion.csv", "7b10e1e0ea32feec9d216f61e14db4ba99a2f89f4feb8a54763704a59766ffba"),
    ("lifelong.csv", "ef7e50ce53ef5f774edcc81b70ec7d97a39b90372cfc7c195d0433050124e038"),
    ("models/generic-env1-s1.st", "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7"),
    ("models/generic-env2-s1.st", "7b974e552bc8b4e93697663a660ef6c1ebea59f58fdc7ebc93d62915bee0a8e4"),
    ("models/generic-env3-s1.st", "429c188c64f96fea27b78a5bca783947538e14c5accb2d7be7bcba945b430084"),
    ("models/generic-env4-s1.st", "ae4d39298da1a176b4a1e81e1fdf1a09f8aee53a4ddb0ad8af88accc1a995e3c"),
    ("models/private-env1-s1-r0.st", "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7"),
    ("models/private-env2-s1-r0.st", "eea5d551f4f21ebc99b2793422f43ba5de7d498f01cad8d9130be01702df39d0"),
    ("models/private-env3-s1-r0.st", "3ab316877c42a25fb2bd696695906f05ddbb608b91cec983ced7e5e22e65a97e"),
    ("models/private-env4-s1-r0.st", "638a77b3873aaa76ebd666eddbee33673b4e842edcaee849f428f63508816da3"),
    ("models/shared-1G-s1.st", "ad4616cf71e7faa0443151ef5f4ccf61149f783009199f7b05c29681459d06e2"),
    ("models/shared-2G-s1.st", "9fc7263c848de01e3083d984b6e0562f5b98caa7a0215c684458df83e155af3b"),
    ("models/shared-3G-s1.st", "554005774ae65f4ee99ee049d25f48d919aae840b409f8bdbf8703bd1afd1237"),
    ("models/shared-4G-s1.st", "3ba244e351a83e0cca5d15afcd60dbe4f96d0b7bdf0eb12ed71d85f84c77a6df"),
    (
        "store/seed-1/privates/033d69eba208eb866f54ca6754e7b85d8f61300937362a555ab1014d2dc86f7d.st",
        "710cc762396cd9759f4124e0299ad70575d182b876b7e7d1272005b6ec9fa6e7",
    ),
    (
        "store/seed-1/privates/38879b3576be0ce8318117dbf6e203e19ac002337a7ad6cb189ad1ff70773eab.st",
        "eea5d551f4f21ebc99b2793422f43ba5de7d498f01cad8d9130be01702df39d0",
    ),
    (
        "store/seed-1/privates/b8044d5e4568465fe530e20b95c62b5e8a8a1a2e12f55c0b1fee4d76e700eb98.st",
        "3ab316877c42a25fb2bd696695906f05ddbb608b91cec983ced7e5e22e65a97e",
    ),
    (
        "store/seed-1/privates/c2ff6068540eac7b7f5c6cad35fe7c16e26ad1239b1061994c741a42accb5011.st",
        "638a77b3873aaa76ebd666eddbee33673b4e842edcaee849f428f63508816da3",
    ),
    ("store/seed-1/shared/000001.st", "ad4616cf71e7faa0443151ef5f4ccf61149f783009199f7b05c29681459d06e2"),
    ("store/seed-1/shared/000002.st", "9fc7263c848de01e3083d984b6e0562f5b98caa7a0215c684458df83e155af3b"),
    ("store/seed-1/shared/000003.st", "554005774ae65f4ee99ee049d25f48d919aae840b409f8bdbf8703bd1afd1237"),
    ("store/seed-1/shared/000004.st", "3ba244e351a83e0cca5d15afcd60dbe4f96d0b7bdf0eb12ed71d85f84c77a6df"),
    ("table1.csv", "591db524f6f4c91aad7086b0f7a0702d237a68c6be036083371f5c6b40afa40a"),
];

const TRANSFER: &[(&str, &str)] = &[
    ("curves-transfer.csv", "f5a224db3743c4765fe51cdf766d66eab382d1dfbc482f751854a5cab8a158f2"),
    ("transfer.csv", "4cf5e806acf7d450f4b8e22f4fed130fa1128df3cb8c4fce278419ea952f5523"),
];

#[test]
fn lifelong_seed_1_gives_its_reference_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ll");
    let out_s = out.to_str().unwrap();
    ok(
        &[
            "lifelong",
            "--seeds",
            "1",
            "--steps",
            "3000",
            "--samples",
            "1000",
            "--retention-episodes",
            "20",
            "--recipe",
            "paper",
            "--quiet",
            "--out",
            out_s,
        ],
        dir.path(),
    );
    assert_digests("lifelong --seeds 1", &out, LIFELONG);

    // Fig. 8 from the loop's 4G: scratch, parameters and features in test3.
    let shared = out.join("models/shared-4G-s1.st");
    let tr = dir.path().join("tr");
    ok(
        &[
            "reproduce",
            "transfer",
            "--seeds",
            "1",
            "--test-steps",
            "3000",
            "--from",
            shared.to_str().unwrap(),
            "--recipe",
            "paper",
            "--quiet",
            "--out",
            tr.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_digests("reproduce transfer --seeds 1", &tr, TRANSFER);
}

#[test]
fn table1_seed_1_gives_its_reference_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("t1");
    ok(
        &[
            "reproduce",
            "table1",
            "--seeds",
            "1",
            "--steps",
            "3000",
            "--test-steps",
            "3000",
            "--samples",
            "1000",
            "--recipe",
            "paper",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        dir.path(),
    );
    assert_digests("reproduce table1 --seeds 1", &out, TABLE1);
}
