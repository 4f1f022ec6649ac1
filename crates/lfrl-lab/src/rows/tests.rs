use super::*;

/// The header line `csv` writes for `row`'s fields.
fn header_of<T: Serialize>(row: &T) -> String {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.serialize(row).expect("row serializes");
    let text = String::from_utf8(writer.into_inner().expect("flush to memory")).expect("utf-8 csv");
    text.lines().next().expect("a header line").to_string()
}

/// `rows` written and read back.
fn round_trip<R: CsvRow + PartialEq + std::fmt::Debug + Clone>(rows: &[R]) -> String {
    assert_eq!(header_of(&rows[0]), R::HEADER.join(","), "the header names the row's fields");
    let bytes = to_csv(rows.iter().cloned()).unwrap();
    let text = String::from_utf8(bytes).unwrap();
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let back: Vec<R> = reader.deserialize().collect::<Result<_, _>>().unwrap();
    assert_eq!(back, rows, "{text}");
    text
}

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
    let empty = String::from_utf8(to_csv(Vec::<TransferRow>::new()).unwrap()).unwrap();
    assert_eq!(empty, format!("{}\n", TransferRow::HEADER.join(",")));
}

#[test]
fn every_row_reads_back_what_it_wrote() {
    let text = round_trip(&[LifelongRow {
        arena: "env1".into(),
        approach: Approach::Lfrl,
        seed: 1,
        steps_to_requirement: None,
        mean_return: Some(1.5),
        robot: 0,
        wall_s_to_requirement: None,
        last5_return: None,
        env_steps: 10,
        init: None,
    }]);
    assert!(text.ends_with("env1,lfrl,1,,1.5,0,,,10,\n"), "{text}");
    let text = round_trip(&[CurveRow {
        approach: Approach::Scratch,
        arena: "env1".into(),
        seed: 1,
        robot: 0,
        episode: 0,
        global_step: 7,
        episodic_return: Decimals(-1.5),
    }]);
    assert!(text.ends_with("scratch,env1,1,0,0,7,-1.50\n"), "{text}");
    round_trip(&[FusionRow {
        seed: 1,
        generation: 1,
        file: "shared-1G.st".into(),
        r2: Decimals(0.9),
        mse: Decimals(0.1),
        action_agreement: Decimals(0.8),
        seconds: Decimals(1.0),
        inputs: String::new(),
        stopped_at_epoch: Some(3),
    }]);
    round_trip(&[RetentionCsvRow {
        generation: 1,
        seed: 1,
        model: "1G".into(),
        arena: "env1".into(),
        success_rate: Decimals(1.0),
        collision_rate: Decimals(0.0),
        timeout_rate: Decimals(0.0),
        spl: Decimals(0.9),
        mean_score: Decimals(100.0),
    }]);
    round_trip(&[CautiousCsvRow {
        generation: 1,
        seed: 1,
        arena: "env1".into(),
        input: "private-env1-r0".into(),
        success_rate: Decimals(1.0),
        input_success_rate: Decimals(1.0),
        collision_rate: Decimals(0.0),
        input_collision_rate: Decimals(0.0),
        timeout_rate: Decimals(0.0),
        input_timeout_rate: Decimals(0.0),
    }]);
    round_trip(&[Table1Row {
        model: Approach::Shared,
        arena: "test1".into(),
        seed: 1,
        steps_to_requirement: Some(5),
        wall_s: None,
        mean_score: None,
        last5_score: None,
        sim_s_to_requirement: None,
        env_steps: 10,
        wall_s_total: 1.0,
    }]);
    round_trip(&[TransferRow {
        approach: Approach::Params,
        arena: "test1".into(),
        seed: 1,
        steps_to_requirement: None,
        wall_s: None,
        mean_return: None,
        last5_return: None,
    }]);
}
