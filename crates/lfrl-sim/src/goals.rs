//! Goal respawn rules (ML-2018 `respawnGoal.py`), evaluated in f64 on the decimal values of the
//! arena file so that boundary cases (`|x - 0.6| <= 0.4` at x = 1.0) fall as they do in Python.

use rand::Rng;

use crate::arena::{GoalRule, GoalSpec, GridGoalRule};
use crate::world::World;

/// Draws [`GoalSampler::next_goal_within`] makes before it gives up the range.
pub(crate) const RANGE_TRIES: usize = 1_000;

/// The exact decimal value an f32 was written as (`0.6f32` -> `0.6f64`, not 0.6000000238...).
fn decimal(value: f32) -> f64 {
    value.to_string().parse().expect("an f32's Display output parses as f64")
}

/// A compiled goal rule with the previous goal it drew.
#[derive(Clone, Debug)]
enum Rule {
    Grid {
        /// Grid values along either axis.
        values: Vec<f64>,
        /// `admissible[ix * n + iy]`: outside every exclusion box and clear of static shapes.
        admissible: Vec<bool>,
        /// Per-axis distance to the previous goal below which a draw is rejected.
        min_separation: f64,
        /// Previous goal.
        last: [f64; 2],
    },
    List {
        /// Goal points, m.
        points: Vec<[f32; 2]>,
        /// Index of the previous goal.
        last_index: usize,
    },
}

impl Rule {
    /// Compiles a grid rule with `initial` as the previous goal: the grid values, which points
    /// are admissible, and a check that every possible previous goal leaves a next one.
    fn grid(grid: &GridGoalRule, initial: [f64; 2], world: &World) -> Result<Rule, String> {
        let min = decimal(grid.min);
        let max = decimal(grid.max);
        let spacing = decimal(grid.spacing);
        let values = grid_values(min, max, spacing);
        let half = decimal(grid.exclusion_half_size);
        let centres: Vec<[f64; 2]> =
            grid.exclusion_centres.iter().map(|centre| [decimal(centre[0]), decimal(centre[1])]).collect();
        let min_clearance = grid.min_clearance;
        let mut admissible = Vec::with_capacity(values.len() * values.len());
        for &x in &values {
            for &y in &values {
                let excluded =
                    centres.iter().any(|centre| (x - centre[0]).abs() <= half && (y - centre[1]).abs() <= half);
                let clear = min_clearance <= 0.0 || world.static_clearance([x as f32, y as f32]) >= min_clearance;
                admissible.push(!excluded && clear);
            }
        }
        let min_separation = decimal(grid.min_separation);
        let points: Vec<[f64; 2]> = values
            .iter()
            .flat_map(|&x| values.iter().map(move |&y| [x, y]))
            .zip(&admissible)
            .filter_map(|(point, ok)| ok.then_some(point))
            .collect();
        if points.is_empty() {
            return Err("the grid rule admits no goal at all".into());
        }
        let separated =
            |a: [f64; 2], b: [f64; 2]| !((a[0] - b[0]).abs() < min_separation && (a[1] - b[1]).abs() < min_separation);
        for last in std::iter::once(initial).chain(points.iter().copied()) {
            if !points.iter().any(|point| separated(*point, last)) {
                return Err(format!(
                    "after a goal at ({}, {}) no grid point is min_separation = {min_separation} away",
                    last[0], last[1]
                ));
            }
        }
        Ok(Rule::Grid { values, admissible, min_separation, last: initial })
    }
}

/// What a goal rule remembers of the goal it drew last, which the next draw depends on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PreviousGoal {
    /// A grid rule's previous goal, m, in the decimal f64 it was drawn in.
    Point([f64; 2]),
    /// A list rule's index of the previous goal.
    Index(usize),
}

/// Draws goals and remembers the previous one.
#[derive(Clone, Debug)]
pub(crate) struct GoalSampler {
    rule: Rule,
    initial: [f32; 2],
    /// `initial` as decimal f64.
    initial_decimal: [f64; 2],
}

impl GoalSampler {
    /// Compiles a goal spec; errors if some previous goal would leave no admissible next goal.
    pub(crate) fn new(spec: &GoalSpec, world: &World) -> Result<GoalSampler, String> {
        let initial = [decimal(spec.initial[0]), decimal(spec.initial[1])];
        let rule = match &spec.rule {
            GoalRule::List { points } => Rule::List { points: points.clone(), last_index: 0 },
            GoalRule::Grid(grid) => Rule::grid(grid, initial, world)?,
        };
        Ok(GoalSampler { rule, initial: spec.initial, initial_decimal: initial })
    }

    /// The arena's initial goal.
    pub(crate) fn initial(&self) -> [f32; 2] {
        self.initial
    }

    /// Every goal the rule can produce (ignoring the previous-goal rule), in grid/list order.
    pub(crate) fn candidates(&self) -> Vec<[f32; 2]> {
        match &self.rule {
            Rule::Grid { values, admissible, .. } => values
                .iter()
                .flat_map(|&x| values.iter().map(move |&y| [x as f32, y as f32]))
                .zip(admissible)
                .filter_map(|(point, ok)| ok.then_some(point))
                .collect(),
            Rule::List { points, .. } => points.clone(),
        }
    }

    /// Forgets the history: the previous goal becomes the initial goal (list index 0).
    pub(crate) fn restart(&mut self) {
        match &mut self.rule {
            Rule::Grid { last, .. } => *last = self.initial_decimal,
            Rule::List { last_index, .. } => *last_index = 0,
        }
    }

    /// What the rule remembers of the previous goal ([`EnvState::previous_goal`](crate::EnvState)).
    pub(crate) fn previous(&self) -> PreviousGoal {
        match &self.rule {
            Rule::Grid { last, .. } => PreviousGoal::Point(*last),
            Rule::List { last_index, .. } => PreviousGoal::Index(*last_index),
        }
    }

    /// Puts back what [`GoalSampler::previous`] took; refuses a memory of another kind of rule,
    /// or a list index out of range.
    pub(crate) fn set_previous(&mut self, previous: PreviousGoal) -> Result<(), String> {
        match (&mut self.rule, previous) {
            (Rule::Grid { last, .. }, PreviousGoal::Point(point)) if point.iter().all(|v| v.is_finite()) => {
                *last = point;
            }
            (Rule::List { points, last_index }, PreviousGoal::Index(index)) if index < points.len() => {
                *last_index = index;
            }
            (Rule::Grid { .. }, other) => {
                return Err(format!("the grid goal rule needs a previous point, got {other:?}"));
            }
            (Rule::List { points, .. }, other) => {
                return Err(format!(
                    "the list goal rule of {} points needs an index below it, got {other:?}",
                    points.len()
                ));
            }
        }
        Ok(())
    }

    /// [`GoalSampler::next_goal`] within `range` metres (straight-line) of `from`: the rule's
    /// draws until one is that near, each rejected draw forgotten (the rule's memory of the
    /// previous goal is put back), and after [`RANGE_TRIES`] the rule's next draw wherever it
    /// lands. `None`: the rule's draw.
    pub(crate) fn next_goal_within(&mut self, rng: &mut impl Rng, from: [f32; 2], range: Option<f32>) -> [f32; 2] {
        let Some(range) = range else { return self.next_goal(rng) };
        let previous = self.previous();
        for _ in 0..RANGE_TRIES {
            let goal = self.next_goal(rng);
            if (goal[0] - from[0]).hypot(goal[1] - from[1]) <= range {
                return goal;
            }
            self.set_previous(previous).expect("the rule's own memory");
        }
        self.next_goal(rng)
    }

    /// Draws the next goal and remembers it as the previous one.
    pub(crate) fn next_goal(&mut self, rng: &mut impl Rng) -> [f32; 2] {
        match &mut self.rule {
            Rule::Grid { values, admissible, min_separation, last } => {
                let n = values.len();
                loop {
                    let ix = rng.random_range(0..n);
                    let iy = rng.random_range(0..n);
                    let (x, y) = (values[ix], values[iy]);
                    if !admissible[ix * n + iy] {
                        continue;
                    }
                    if (x - last[0]).abs() < *min_separation && (y - last[1]).abs() < *min_separation {
                        continue;
                    }
                    *last = [x, y];
                    return [x as f32, y as f32];
                }
            }
            Rule::List { points, last_index } => {
                let mut index = *last_index;
                while index == *last_index {
                    index = rng.random_range(0..points.len());
                }
                *last_index = index;
                points[index]
            }
        }
    }
}

/// `min, min + spacing, ..., max`; as `k / (1 / spacing)` when both `min / spacing` and
/// `1 / spacing` are integers, which is how `randrange(-12, 13) / 10` spells 0.1 steps.
fn grid_values(min: f64, max: f64, spacing: f64) -> Vec<f64> {
    let count = ((max - min) / spacing + 1e-9).floor() as i64 + 1;
    let first = min / spacing;
    let divisor = 1.0 / spacing;
    let integral = |value: f64| (value - value.round()).abs() < 1e-9;
    if integral(first) && integral(divisor) {
        let first = first.round() as i64;
        let divisor = divisor.round();
        (0..count).map(|k| (first + k) as f64 / divisor).collect()
    } else {
        (0..count).map(|k| min + k as f64 * spacing).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robotis_grid_values_are_exact_tenths() {
        let values = grid_values(-1.2, 1.2, 0.1);
        assert_eq!(values.len(), 25);
        assert_eq!(values[0], -1.2);
        assert_eq!(values[10], -0.2);
        assert_eq!(values[12], 0.0);
        assert_eq!(values[24], 1.2);
    }

    #[test]
    fn decimal_recovers_the_written_value() {
        assert_eq!(decimal(0.6), 0.6);
        assert_eq!(decimal(-1.2), -1.2);
        assert_eq!(1.0 - decimal(0.6), 0.4);
    }
}
