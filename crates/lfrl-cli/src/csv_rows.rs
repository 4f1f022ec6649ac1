//! What the CSV files share: a header written before any row, and numbers with a fixed count
//! of decimals. Each file's row is a `#[derive(Serialize)]` struct beside its writer.

use serde::{Serialize, Serializer};

/// A number written with `N` decimals, as `format!("{:.N}")` writes it: `Decimals::<2>(1.0)` is
/// `1.00`. An `f32` widened to `f64` is written the same (the widening is exact, and so is the
/// rounding of the formatting).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decimals<const N: usize>(pub f64);

impl<const N: usize> Serialize for Decimals<N> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.collect_str(&format_args!("{:.*}", N, self.0))
    }
}

/// A CSV writer into `sink` whose first line is `header`, there even when no row follows. The
/// rows are serialized structs whose fields are the header's columns, in its order.
pub fn writer_with_header<W: std::io::Write>(sink: W, header: &[&str]) -> csv::Result<csv::Writer<W>> {
    let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(sink);
    writer.write_record(header)?;
    Ok(writer)
}

/// The header line `csv` writes for `row`'s fields, for tests that a file's header matches its
/// row.
#[cfg(test)]
pub fn header_of<T: Serialize>(row: &T) -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.serialize(row).expect("row serializes");
    let text = String::from_utf8(writer.into_inner().expect("flush to memory")).expect("utf-8 csv");
    text.lines().next().expect("a header line").to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One value as a CSV cell.
    fn cell<T: Serialize>(value: T) -> String {
        let mut writer = csv::WriterBuilder::new().has_headers(false).from_writer(Vec::new());
        writer.serialize([value]).expect("cell serializes");
        String::from_utf8(writer.into_inner().expect("flush to memory")).expect("utf-8 csv").trim_end().to_string()
    }

    #[test]
    fn decimals_write_what_format_writes_for_f32() {
        let mut values: Vec<f32> = vec![0.0, -0.0, 0.005, 0.015, 0.125, 1.005, -2.675, 123.456_79, 1e-7, 3.4e38];
        let mut x = 0x1234_5678u32;
        for _ in 0..10_000 {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            values.push(f32::from_bits(x));
        }
        for v in values.into_iter().filter(|v| v.is_finite()) {
            assert_eq!(cell(Decimals::<2>(f64::from(v))), format!("{v:.2}"));
            assert_eq!(cell(Decimals::<3>(f64::from(v))), format!("{v:.3}"));
            assert_eq!(cell(Decimals::<4>(f64::from(v))), format!("{v:.4}"));
        }
    }

    #[test]
    fn the_header_comes_first_even_without_rows() {
        let writer = writer_with_header(Vec::new(), &["a", "b"]).unwrap();
        assert_eq!(writer.into_inner().unwrap(), b"a,b\n");
        let mut writer = writer_with_header(Vec::new(), &["a", "b"]).unwrap();
        writer.serialize((1u32, Decimals::<2>(0.3))).unwrap();
        assert_eq!(String::from_utf8(writer.into_inner().unwrap()).unwrap(), "a,b\n1,0.30\n");
    }
}
