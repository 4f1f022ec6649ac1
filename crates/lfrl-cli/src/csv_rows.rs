//! What the CSV files share: a header written before any row, and numbers with a fixed count
//! of decimals, from `lfrl_lab::rows` (where the experiments' row types are); the train logs'
//! rows (`observer.rs`, `metrics_log.rs`) are `#[derive(Serialize)]` structs beside their writers.

pub use lfrl_lab::rows::{Decimals, writer_with_header};

/// The header line `csv` writes for `row`'s fields, for tests that a file's header matches its
/// row.
#[cfg(test)]
pub fn header_of<T: serde::Serialize>(row: &T) -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.serialize(row).expect("row serializes");
    let text = String::from_utf8(writer.into_inner().expect("flush to memory")).expect("utf-8 csv");
    text.lines().next().expect("a header line").to_string()
}
