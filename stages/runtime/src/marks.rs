//! End-of-recording marks. A mark travels on its own topic, so it can overtake the data it
//! closes: it carries the data topic's `next_sequence` at the time it was sent, and a reader
//! knows it has everything the mark counts once it has seen the message before that.

/// Whether every message before `next` (a mark's `next_sequence`) has come, given the highest
/// sequence seen on the data topic (`None`: nothing yet). A mark with `next == 0` counts none.
pub fn all_in(latest: Option<u64>, next: u64) -> bool {
    next == 0 || latest.is_some_and(|s| s + 1 >= next)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_mark_is_complete_once_the_message_before_its_next_sequence_came() {
        assert!(all_in(None, 0), "a mark of nothing is complete");
        assert!(!all_in(None, 1));
        assert!(!all_in(Some(3), 5), "message 4 is still on its way");
        assert!(all_in(Some(4), 5));
        assert!(all_in(Some(9), 5), "later messages came too");
    }
}
