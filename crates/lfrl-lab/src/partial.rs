//! What a stop request left out of an experiment: the label of its tables and pictures, and of
//! its folder's manifest.

use serde::{Deserialize, Serialize};

/// What a signal (a stop request) left out of an experiment's output.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Partial {
    /// `stopped by a signal after 2 of 4 rounds`: a picture's title says it.
    pub what: String,
    /// `env3's training was cut short and its runs dropped`, ..: the Markdown and the message
    /// say them too.
    pub details: Vec<String>,
}

impl Partial {
    /// A label without details.
    pub fn new(what: String) -> Partial {
        Partial { what, details: Vec::new() }
    }

    /// The line at the top of a Markdown report: `**Partial: stopped .. rounds**: env3's .. .`
    pub fn markdown(&self) -> String {
        let details = if self.details.is_empty() { String::new() } else { format!(": {}", self.details.join("; ")) };
        format!("**Partial: {}**{details}.\n\n", self.what)
    }

    /// `stopped .. rounds: env3's ..; env4 not run`, for a message.
    pub fn line(&self) -> String {
        if self.details.is_empty() { self.what.clone() } else { format!("{}: {}", self.what, self.details.join("; ")) }
    }

    /// A picture's title with the label: `Fig. 6 .. (partial: stopped .. rounds)`.
    pub fn title(&self, title: &str) -> String {
        format!("{title} (partial: {})", self.what)
    }

    /// An experiment's label when the lifelong loop it ran first was stopped: the loop's, with
    /// `then` (`no test run`) after its details.
    pub fn of_loop(loop_partial: &Partial, then: &str) -> Partial {
        Partial {
            what: format!("{} in the lifelong loop", loop_partial.what),
            details: [loop_partial.details.clone(), vec![then.to_string()]].concat(),
        }
    }

    /// The label of an experiment whose batch of `planned` runs kept only `kept` (those a stop
    /// cut short or kept from starting are dropped), `None` when it kept them all: `stopped by
    /// a signal after 3 of 6 test runs` (`runs` = `test runs`), and what a cell of no runs says
    /// (`a cell`, [`NOT_RUN`](crate::NOT_RUN)).
    pub fn of_batch(kept: usize, planned: usize, runs: &str, cell: &str) -> Option<Partial> {
        if kept >= planned {
            return None;
        }
        let dropped = planned - kept;
        Some(Partial {
            what: format!("stopped by a signal after {kept} of {planned} {runs}"),
            details: vec![format!(
                "{dropped} run{} cut short or not started {} dropped; {cell} without runs says \"{}\"",
                if dropped == 1 { "" } else { "s" },
                if dropped == 1 { "is" } else { "are" },
                crate::NOT_RUN
            )],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_partial_label_says_what_is_missing_in_each_place() {
        let mut partial = Partial::new("stopped by a signal after 1 of 3 rounds".into());
        assert_eq!(partial.markdown(), "**Partial: stopped by a signal after 1 of 3 rounds**.\n\n");
        assert_eq!(partial.line(), "stopped by a signal after 1 of 3 rounds");
        partial.details = vec!["env2's training was cut short and its runs dropped".into(), "env3 not run".into()];
        assert_eq!(
            partial.markdown(),
            "**Partial: stopped by a signal after 1 of 3 rounds**: env2's training was cut short and its runs \
             dropped; env3 not run.\n\n"
        );
        assert_eq!(
            partial.line(),
            "stopped by a signal after 1 of 3 rounds: env2's training was cut short and its runs dropped; env3 not run"
        );
        assert_eq!(partial.title("Fig. 6"), "Fig. 6 (partial: stopped by a signal after 1 of 3 rounds)");
        let then = Partial::of_loop(&partial, "no test run");
        assert_eq!(then.what, "stopped by a signal after 1 of 3 rounds in the lifelong loop");
        assert_eq!(then.details.last().map(String::as_str), Some("no test run"));
    }

    #[test]
    fn a_batch_cut_short_says_how_many_runs_it_dropped() {
        assert_eq!(Partial::of_batch(6, 6, "test runs", "a cell"), None);
        let one = Partial::of_batch(5, 6, "test runs", "a cell").unwrap();
        assert_eq!(one.what, "stopped by a signal after 5 of 6 test runs");
        assert_eq!(one.details, ["1 run cut short or not started is dropped; a cell without runs says \"not run\""]);
        let two = Partial::of_batch(1, 3, "runs", "an approach").unwrap();
        assert_eq!(
            two.details,
            ["2 runs cut short or not started are dropped; an approach without runs says \"not run\""]
        );
    }
}
