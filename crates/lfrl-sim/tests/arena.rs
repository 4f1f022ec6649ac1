//! Arena files: builtins, TOML errors with line numbers, validation, round trips.

use lfrl_sim::{ArenaSpec, Env, Error, GoalRule, Motion, SimConfig};

fn env2_text() -> String {
    ArenaSpec::builtin("env2").unwrap().to_toml_string()
}

/// 1-based line of the first occurrence of `needle` in `text`.
fn line_of(text: &str, needle: &str) -> usize {
    let offset = text.find(needle).unwrap_or_else(|| panic!("`{needle}` not in\n{text}"));
    text[..offset].matches('\n').count() + 1
}

#[test]
fn builtins_load_and_round_trip() {
    assert_eq!(ArenaSpec::builtin_names(), ["env1", "env2", "env3", "env4", "test1", "test2", "test3", "office"]);
    assert_eq!(ArenaSpec::paper_names(), &ArenaSpec::builtin_names()[..7]);
    for name in ArenaSpec::builtin_names() {
        let arena = ArenaSpec::builtin(name).unwrap();
        assert_eq!(arena.name, *name);
        assert!(!arena.description.is_empty());
        assert!(arena.score_requirement.is_some_and(|r| r > 0.0), "{name}: every built-in has a score requirement");
        let text = arena.to_toml_string();
        let back = ArenaSpec::from_toml_str(&text).unwrap_or_else(|error| panic!("{name}: {error}\n{text}"));
        assert_eq!(back, arena, "{name}");
        assert_eq!(ArenaSpec::load(name).unwrap(), arena);
    }
    assert_eq!(ArenaSpec::builtin("env5"), None);
}

#[test]
fn builtin_stages_match_the_spec() {
    let env1 = ArenaSpec::builtin("env1").unwrap();
    assert_eq!(env1.scale(), 4.0);
    assert!(env1.obstacles.is_empty() && env1.moving.is_empty());
    assert_eq!((env1.rewards.collision, env1.rewards.goal), (-200.0, 200.0));
    let env2 = ArenaSpec::builtin("env2").unwrap();
    assert_eq!(env2.obstacles.len(), 4);
    assert_eq!((env2.rewards.collision, env2.rewards.goal), (-150.0, 200.0));
    let env3 = ArenaSpec::builtin("env3").unwrap();
    assert!(matches!(env3.moving[0].motion, Motion::Rotation { rate: 0.15708, pivot: [0.0, 0.0] }));
    assert_eq!(env3.moving[0].shapes.len(), 4);
    let env4 = ArenaSpec::builtin("env4").unwrap();
    assert_eq!(env4.scale(), 5.0);
    assert_eq!(env4.obstacles.len(), 8);
    assert_eq!((env4.start.x, env4.start.y, env4.start.yaw), (-0.7, 0.0, 0.0));
    assert_eq!((env4.rewards.collision, env4.rewards.goal), (-500.0, 1000.0));
    let proximity = env4.rewards.proximity.clone().unwrap();
    assert_eq!((proximity.value, proximity.distance), (-5.0, 0.5));
    let GoalRule::List { points } = &env4.goals.rule else {
        panic!("env4 uses the goal list");
    };
    assert_eq!(points.len(), 13);
    for arena in [&env1, &env2, &env3, &env4] {
        assert_eq!(arena.goals.initial, [0.6, 0.0]);
        assert_eq!(arena.step_limit, 500);
    }
}

#[test]
fn unknown_field_is_refused_with_line_and_name() {
    let text = env2_text().replacen("radius = 0.15", "radiuss = 0.15", 1);
    let expected_line = line_of(&text, "radiuss");
    let error = ArenaSpec::from_toml_str(&text).unwrap_err();
    let message = error.to_string();
    assert!(matches!(error, Error::Parse { line, .. } if line == expected_line), "{message}");
    assert!(message.contains(&format!("line {expected_line}")), "{message}");
    assert!(message.contains("radiuss"), "{message}");
}

#[test]
fn hand_written_typos_name_line_and_field() {
    let builtin = include_str!("../../../arenas/env3.toml");
    for (from, to, field) in [
        ("rate = 0.15708", "rat = 0.15708", "rat"),
        ("collision = -150.0", "colision = -150.0", "colision"),
        ("min_separation = 1.0", "min_separation = \"far\"", "min_separation"),
        ("step_limit = 500", "step_limit = -3", "step_limit"),
        ("{ rotation = {", "{ rotate = {", "rotate"),
        ("radius = 0.15 }", "radius = 0.15, radiuss = 1 }", "radiuss"),
        ("[-0.6, 0.6], radius", "[-0.6, \"a\"], radius", "centre"),
    ] {
        let text = builtin.replacen(from, to, 1);
        assert_ne!(text, builtin, "`{from}` not found");
        let line = line_of(&text, to);
        let message = ArenaSpec::from_toml_str(&text).unwrap_err().to_string();
        assert!(message.starts_with(&format!("arena file line {line}")), "{to}: {message}");
        assert!(message.contains(field), "{to}: {message}");
    }
    let message = ArenaSpec::from_toml_str(&builtin.replacen("[goals]", "[goals", 1)).unwrap_err().to_string();
    assert!(message.contains("arena file line"), "{message}");
    let missing = builtin.replacen("step_limit = 500\n", "", 1);
    let message = ArenaSpec::from_toml_str(&missing).unwrap_err().to_string();
    assert!(message.contains("step_limit"), "{message}");
}

#[test]
fn a_table_of_two_kinds_and_an_overflowing_number_are_explained() {
    let builtin = ArenaSpec::builtin_source("env3").unwrap();
    assert_eq!(ArenaSpec::from_toml_str(builtin).unwrap(), ArenaSpec::builtin("env3").unwrap());
    assert!(builtin.starts_with("# ROBOTIS"), "the source keeps its comments");
    let two = builtin.replacen(
        "{ circle = { centre = [-0.6, -0.6], radius = 0.15 } }",
        "{ circle = { centre = [-0.6, -0.6], radius = 0.15 }, box = { centre = [1.0, 1.0], size = [0.1, 0.1] } }",
        1,
    );
    assert_ne!(two, builtin);
    let message = ArenaSpec::from_toml_str(&two).unwrap_err().to_string();
    assert!(
        message.contains("expected exactly one kind, found more than one (a shape is `circle` or `box`"),
        "{message}"
    );
    let message =
        ArenaSpec::from_toml_str(&builtin.replacen("rate = 0.15708", "rate = 1e39", 1)).unwrap_err().to_string();
    assert!(message.contains("`moving[0].motion.rotation.rate`: must be finite, got inf (numbers beyond"), "{message}");
    let twice = builtin.replacen("step_limit = 500\n", "step_limit = 500\nstep_limit = 400\n", 1);
    let line = line_of(&twice, "step_limit = 400");
    let message = ArenaSpec::from_toml_str(&twice).unwrap_err().to_string();
    assert_eq!(message, format!("arena file line {line}, column 1: duplicate key `step_limit`"));
}

#[test]
fn semantic_errors_name_the_field() {
    let env2 = ArenaSpec::builtin("env2").unwrap();
    let text = env2.to_toml_string();
    let cases = [
        (text.replacen("radius = 0.15", "radius = -0.1", 1), "obstacles[0].circle.radius", "-0.1"),
        (text.replacen("step_limit = 500", "step_limit = 0", 1), "step_limit", "at least 1"),
        (text.replacen("spacing = 0.1", "spacing = 0.0", 1), "goals.rule.grid.spacing", "positive"),
    ];
    for (text, field, detail) in cases {
        let message = ArenaSpec::from_toml_str(&text).unwrap_err().to_string();
        assert!(message.contains(field) && message.contains(detail), "{message}");
    }

    let mut arena = ArenaSpec::builtin("env4").unwrap();
    arena.goals.rule = GoalRule::List { points: vec![] };
    let message = arena.validate().unwrap_err().to_string();
    assert!(message.contains("goals.rule.list.points"), "{message}");

    let mut arena = ArenaSpec::builtin("env2").unwrap();
    arena.start.x = 0.6;
    arena.start.y = 0.6;
    let message = Env::new(arena, SimConfig::default()).err().unwrap().to_string();
    assert!(message.contains("field `start`") && message.contains("overlaps"), "{message}");

    let mut arena = ArenaSpec::builtin("env4").unwrap();
    arena.goals.rule = GoalRule::List { points: vec![[0.6, 0.0], [0.2, 0.2]] };
    let message = arena.validate().unwrap_err().to_string();
    assert!(message.contains("goals.rule.list.points[1]") && message.contains("inside"), "{message}");

    let mut arena = ArenaSpec::builtin("env1").unwrap();
    if let GoalRule::Grid(grid) = &mut arena.goals.rule {
        grid.min_separation = 5.0;
    }
    let message = arena.validate().unwrap_err().to_string();
    assert!(message.contains("goals.rule") && message.contains("min_separation"), "{message}");

    let mut arena = ArenaSpec::builtin("env1").unwrap();
    arena.obstacles.push(lfrl_sim::Shape::Polygon { points: vec![[0.5, 0.5], [1.0, 0.5], [0.6, 0.6], [0.5, 1.0]] });
    let message = arena.validate().unwrap_err().to_string();
    assert!(message.contains("obstacles[0].polygon.points") && message.contains("convex"), "{message}");

    let message =
        Env::new(ArenaSpec::builtin("env1").unwrap(), SimConfig { laser_noise_std: -1.0, ..SimConfig::default() })
            .err()
            .unwrap()
            .to_string();
    assert!(message.contains("laser_noise_std") && message.contains("-1"), "{message}");
}

#[test]
fn load_by_path_and_unknown_names() {
    let message = ArenaSpec::load("env9").unwrap_err().to_string();
    for name in ArenaSpec::builtin_names() {
        assert!(message.contains(name), "{message}");
    }
    assert!(message.contains("env9"));

    let directory = std::env::temp_dir().join(format!("lfrl-sim-test-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    let good = directory.join("mine.toml");
    let mut arena = ArenaSpec::builtin("test3").unwrap();
    arena.name = "mine".into();
    std::fs::write(&good, arena.to_toml_string()).unwrap();
    assert_eq!(ArenaSpec::load(good.to_str().unwrap()).unwrap(), arena);

    let bad = directory.join("bad.toml");
    std::fs::write(&bad, env2_text().replacen("radius = 0.15", "radiuss = 0.15", 1)).unwrap();
    let message = ArenaSpec::from_path(&bad).unwrap_err().to_string();
    assert!(message.contains("bad.toml") && message.contains("radiuss"), "{message}");
    let message = ArenaSpec::from_path(&directory.join("missing.toml")).unwrap_err().to_string();
    assert!(message.contains("missing.toml"), "{message}");

    // Paths that do not exist, and folders, are read as files: the error names the file.
    let missing = directory.join("missing.toml");
    let error = ArenaSpec::load(missing.to_str().unwrap()).unwrap_err();
    assert!(matches!(error, Error::Io { .. }), "{error}");
    assert!(error.to_string().starts_with(&format!("cannot read arena file {}: ", missing.display())), "{error}");
    let error = ArenaSpec::load("some.toml").unwrap_err();
    assert!(error.to_string().starts_with("cannot read arena file some.toml: "), "{error}");
    let error = ArenaSpec::load(directory.to_str().unwrap()).unwrap_err();
    assert!(matches!(error, Error::Io { .. }), "{error}");
    std::fs::remove_dir_all(&directory).unwrap();
}

/// Regression: `Io` and `File` both printed their cause and returned it as `source()`, so
/// anyhow's `{:#}` showed every arena error twice.
#[test]
fn file_errors_print_their_cause_once() {
    let directory = std::env::temp_dir().join(format!("lfrl-sim-chain-{}", std::process::id()));
    std::fs::create_dir_all(&directory).unwrap();
    let bad = directory.join("bad.toml");
    std::fs::write(&bad, env2_text().replacen("radius = 0.15", "radius = \"big\"", 1)).unwrap();
    let error = ArenaSpec::from_path(&bad).unwrap_err();
    assert!(std::error::Error::source(&error).is_none(), "the message is complete on its own");
    let line = line_of(&env2_text(), "radius = 0.15");
    let want = format!("arena file {}, line {line}, column 10: field `radius`: invalid type", bad.display());
    assert!(error.to_string().starts_with(&want), "{error}");
    let error = ArenaSpec::from_path(&directory.join("missing.toml")).unwrap_err();
    assert!(std::error::Error::source(&error).is_none(), "{error}");
    std::fs::remove_dir_all(&directory).unwrap();
}

/// Regression: a start, an initial goal, a list goal or a grid range beyond the walls loaded,
/// and the robot was placed (or sent) into the void outside the arena.
#[test]
fn start_and_goals_outside_the_walls_are_refused() {
    let env1 = include_str!("../../../arenas/env1.toml");
    let bounds =
        "lies outside the walls (x -1.895..1.895, y -1.895..1.895: the walls' bounds less the robot radius 0.105)";
    let cases = [
        (env1.replacen("x = 0.0", "x = 9.0", 1), "field `start`", "start (9, 0)"),
        (env1.replacen("initial = [0.6, 0.0]", "initial = [5.0, 5.0]", 1), "field `goals.initial`", "goal (5, 5)"),
        (
            env1.replacen("min = -1.2\nmax = 1.2", "min = -5.0\nmax = 5.0", 1),
            "field `goals.rule.grid.min`",
            "grid corner (-5, -5) of the range -5..5",
        ),
        (env1.replacen("max = 1.2", "max = 2.5", 1), "field `goals.rule.grid.max`", "grid corner (2.5, 2.5)"),
    ];
    for (text, field, detail) in cases {
        let error = ArenaSpec::from_toml_str(&text).unwrap_err();
        let message = error.to_string();
        assert!(matches!(error, Error::InvalidArena { .. }), "{message}");
        assert!(message.contains(field) && message.contains(detail) && message.contains(bounds), "{message}");
    }

    // env4: the 5 x 5 m plaza; a list goal beyond its east wall.
    let mut arena = ArenaSpec::builtin("env4").unwrap();
    let GoalRule::List { points } = &mut arena.goals.rule else { panic!("env4 uses the goal list") };
    points[3] = [3.0, 0.5];
    let message = arena.validate().unwrap_err().to_string();
    assert!(
        message.contains("field `goals.rule.list.points[3]`")
            && message.contains("goal (3, 0.5) lies outside the walls (x -2.395..2.395, y -2.395..2.395"),
        "{message}"
    );

    // A goal between the inner wall face (1.85) and the margin still loads.
    let mut arena = ArenaSpec::builtin("env1").unwrap();
    arena.goals.initial = [0.6, -1.82];
    arena.validate().unwrap();
}

/// Goal rules under which reaching a goal reaches the next at once (a reward on every step),
/// and arenas too large to map, are refused.
#[test]
fn goal_rules_that_farm_rewards_and_oversized_arenas_are_refused() {
    let refused = |arena: &ArenaSpec, needle: &str| {
        let message = arena.validate().unwrap_err().to_string();
        assert!(message.contains(needle), "{needle:?} missing from {message}");
    };
    let env4 = ArenaSpec::builtin("env4").unwrap();
    let mut arena = env4.clone();
    let GoalRule::List { points } = &mut arena.goals.rule else { panic!("env4 uses the goal list") };
    points[5] = points[2];
    refused(&arena, "field `goals.rule.list.points[5]`: (0.5, -1.9) is closer than the goal radius 0.2 to points[2]");
    let mut arena = env4.clone();
    arena.goals.initial = [-1.0, 1.0]; // points[5]
    refused(&arena, "field `goals.initial`: (-1, 1) is points[5] of the list, which can be drawn next");

    let env1 = ArenaSpec::builtin("env1").unwrap();
    let mut arena = env1.clone();
    let GoalRule::Grid(grid) = &mut arena.goals.rule else { panic!("env1 uses the goal grid") };
    grid.min_separation = 0.0;
    refused(&arena, "field `goals.rule.grid.min_separation`: must be at least the goal radius 0.2");
    let mut arena = env1.clone();
    let GoalRule::Grid(grid) = &mut arena.goals.rule else { panic!("env1 uses the goal grid") };
    grid.spacing = 0.0005; // 4,801 values per axis: 23 million points to compile
    refused(&arena, "gives 4801 grid values per axis");

    let mut arena = env1.clone();
    let lfrl_sim::Shape::Box { centre, size, .. } = &mut arena.walls[0] else { panic!("env1's walls are boxes") };
    (*centre, *size) = ([0.0, 1e9], [2e9, 0.15]);
    refused(&arena, "field `walls`: span 2000000000 m along x; the most is 100 m");
}

/// A point with a third value is refused with its line, as one with a single value is.
#[test]
fn points_with_extra_values_are_refused() {
    let env4 = include_str!("../../../arenas/env4.toml");
    for (from, to) in [
        ("initial = [0.6, 0.0]", "initial = [0.6, 0.0, 99.0]"),
        ("[0.6, 0.0], [1.9, -0.5]", "[0.6, 0.0], [1.9, -0.5, 7.0]"),
        ("box = { centre = [2.425, 0.0]", "box = { centre = [2.425, 0.0, 3.0]"),
    ] {
        assert!(env4.contains(from), "{from}");
        let message = ArenaSpec::from_toml_str(&env4.replacen(from, to, 1)).unwrap_err().to_string();
        assert!(message.contains("invalid length 3, expected an array of length 2, [x, y]"), "{message}");
        assert!(message.contains("line "), "{message}");
    }
}
