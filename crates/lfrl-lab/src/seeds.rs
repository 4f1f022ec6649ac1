//! An experiment's seeds, counted out and bounded.

/// The most seeds an experiment takes: every run's model and curve stay in memory until the
/// tables are written.
pub const MAX_SEEDS: usize = 1000;
/// The most robots per generation of a lifelong loop: each generation fuses this many private
/// models.
pub const MAX_ROBOTS: usize = 64;

/// Why [`seeds`] refused.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SeedsError {
    /// No seed asked for.
    #[error("an experiment needs at least one seed")]
    None,
    /// More than [`MAX_SEEDS`].
    #[error("{count} seeds are more than the most, {MAX_SEEDS}")]
    TooMany {
        /// The seeds asked for.
        count: usize,
    },
    /// Seeds (and their offsets) that would pass `u64::MAX`.
    #[error(
        "{count} seeds from {first} (plus up to {span} for offsets) pass {}; the largest first seed is {largest}",
        u64::MAX
    )]
    TooLarge {
        /// The first seed.
        first: u64,
        /// The seeds asked for.
        count: usize,
        /// The largest offset a run or fusion adds to a seed.
        span: u64,
        /// The largest first seed that would do.
        largest: u64,
    },
}

/// Seeds `first, first + 1, ..` (`count` of them) of an experiment whose runs and fusions add up
/// to `span` to a seed. Refuses none, more than [`MAX_SEEDS`], and a `first` whose seeds would
/// pass `u64::MAX` (they would wrap to 0).
pub fn seeds(first: u64, count: usize, span: u64) -> Result<Vec<u64>, SeedsError> {
    if count == 0 {
        return Err(SeedsError::None);
    }
    if count > MAX_SEEDS {
        return Err(SeedsError::TooMany { count });
    }
    let reach = (count as u64 - 1).saturating_add(span);
    if first.checked_add(reach).is_none() {
        return Err(SeedsError::TooLarge { first, count, span, largest: u64::MAX.saturating_sub(reach) });
    }
    Ok((0..count as u64).map(|i| first + i).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_counts_and_ranges_are_bounded() {
        assert_eq!(seeds(5, 3, 0).unwrap(), [5, 6, 7]);
        assert_eq!(seeds(1, 0, 0), Err(SeedsError::None));
        assert_eq!(seeds(1, usize::MAX, 0), Err(SeedsError::TooMany { count: usize::MAX }));
        assert_eq!(seeds(u64::MAX - 1001, 2, 1000).unwrap(), [u64::MAX - 1001, u64::MAX - 1000]);
        assert_eq!(
            seeds(u64::MAX, 2, 0),
            Err(SeedsError::TooLarge { first: u64::MAX, count: 2, span: 0, largest: u64::MAX - 1 })
        );
    }
}
