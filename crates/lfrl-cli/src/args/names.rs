//! [`Flags`]: which flag set which config field, so an error names what the user typed.

/// Which flags set which config fields, so a config error names the flag the user typed:
/// `--start-e must be in [0, 1], got 2` rather than `invalid config: start_e must be in ..`.
/// The libraries check the values (`DqnConfig::validate` and the like); the CLI only renames.
/// A rule between two fields names the other one in backquotes (`` `sampling` ``), which
/// becomes its flag when the command has one ([`Flags::name`]).
#[derive(Default)]
pub struct Flags {
    /// The fields the flags given set, with those flags.
    given: Vec<(&'static str, &'static str)>,
    /// Every field a flag of the command sets, given or not.
    names: Vec<(&'static str, &'static str)>,
}

impl Flags {
    /// Record that `flag` set `field`, when it was given.
    pub fn set(&mut self, given: bool, field: &'static str, flag: &'static str) {
        self.name(field, flag);
        if given {
            self.given.push((field, flag));
        }
    }

    /// Record that the command has `flag` for `field` (given or not), for the rules that name
    /// another field.
    pub fn name(&mut self, field: &'static str, flag: &'static str) {
        self.names.push((field, flag));
    }

    /// The flag that set `field`, if one did.
    pub fn flag_of(&self, field: &str) -> Option<&'static str> {
        self.given.iter().rev().find(|(f, _)| *f == field).map(|(_, flag)| *flag)
    }

    /// `reason` with each `` `field` `` of a flag of the command as that flag.
    fn rename(&self, reason: &str) -> String {
        let mut reason = reason.to_string();
        for (field, flag) in &self.names {
            reason = reason.replace(&format!("`{field}`"), flag);
        }
        reason
    }

    /// `{flag} {reason}` when a flag set `field`.
    fn named(&self, field: &str, reason: &str) -> Option<anyhow::Error> {
        self.flag_of(field).map(|flag| anyhow::anyhow!("{flag} {}", self.rename(reason)))
    }

    /// A DQN or evaluation config error, named after its flag.
    pub fn rl(&self, error: lfrl_rl::Error) -> anyhow::Error {
        if let lfrl_rl::Error::InvalidConfig { field, reason } = &error
            && let Some(named) = self.named(field, reason)
        {
            return named;
        }
        error.into()
    }

    /// A simulator config error, named after its flag.
    pub fn sim(&self, error: lfrl_sim::Error) -> anyhow::Error {
        if let lfrl_sim::Error::InvalidConfig { field, reason } = &error
            && let Some(named) = self.named(field, reason)
        {
            return named;
        }
        error.into()
    }

    /// A fusion config error, named after its flag.
    pub fn fusion(&self, error: lfrl_fusion::Error) -> anyhow::Error {
        if let lfrl_fusion::Error::InvalidConfig { field, reason } = &error
            && let Some(named) = self.named(field, reason)
        {
            return named;
        }
        error.into()
    }
}
