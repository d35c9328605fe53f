//! Where each scan's `sequence` stands against the scan received before it: how many scans
//! the publisher sent in between (overwritten unprocessed in the one-sample buffer, counted
//! as drops), a repeated or backwards sequence, or a new publisher (a restarted sender),
//! which starts the accounting again. No arithmetic here can overflow or panic, whatever
//! the sender puts in its headers.

/// Where a scan's sequence stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Order {
    /// Above the previous sequence of the same publisher, with the scans in between.
    Next {
        /// Scans sent in between and never received.
        dropped: u64,
    },
    /// Equal to or below the previous sequence of the same publisher.
    Backwards,
    /// The first scan, or the first of another publisher than the previous scan's.
    NewPublisher,
}

/// The publisher `P` (an iceoryx2 publisher id in the runtime) and sequence of the last scan.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sequences<P> {
    last: Option<(P, u64)>,
}

impl<P: Copy + Eq> Sequences<P> {
    /// Nothing received yet.
    pub fn new() -> Self {
        Self { last: None }
    }

    /// Places a scan `sequence` from `publisher` after the last one and remembers it.
    pub fn place(&mut self, publisher: P, sequence: u64) -> Order {
        let order = match self.last {
            Some((last_publisher, last)) if last_publisher == publisher => {
                if sequence > last {
                    Order::Next {
                        dropped: sequence - last - 1,
                    }
                } else {
                    Order::Backwards
                }
            }
            _ => Order::NewPublisher,
        };
        self.last = Some((publisher, sequence));
        order
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn gaps_repeats_and_new_publishers() {
        let mut s = Sequences::new();
        assert_eq!(s.place(1, 100), Order::NewPublisher);
        assert_eq!(s.place(1, 101), Order::Next { dropped: 0 });
        assert_eq!(s.place(1, 105), Order::Next { dropped: 3 });
        assert_eq!(s.place(1, 105), Order::Backwards);
        assert_eq!(s.place(1, 7), Order::Backwards);
        assert_eq!(s.place(1, 8), Order::Next { dropped: 0 });
        assert_eq!(s.place(2, 0), Order::NewPublisher);
        assert_eq!(
            s.place(2, u64::MAX),
            Order::Next {
                dropped: u64::MAX - 1
            }
        );
    }

    proptest! {
        /// One publisher sending increasing sequences, some of which are lost: the drops
        /// counted are exactly the ones lost.
        #[test]
        fn drops_are_exactly_the_lost_scans(
            first in any::<u64>(),
            steps in proptest::collection::vec((1u64..1000, any::<bool>()), 1..200),
        ) {
            let mut s = Sequences::new();
            prop_assert_eq!(s.place(0u8, first), Order::NewPublisher);
            let (mut sequence, mut lost, mut counted) = (first, 0u64, 0u64);
            for (step, received) in steps {
                let Some(next) = sequence.checked_add(step) else { break };
                lost += step - 1;
                sequence = next;
                if received {
                    match s.place(0, sequence) {
                        Order::Next { dropped } => counted += dropped,
                        other => prop_assert!(false, "{other:?}"),
                    }
                } else {
                    lost += 1;
                }
            }
            // Scans lost after the last one received are not known yet.
            let received_last = s.last.map(|(_, q)| q).unwrap_or(first);
            let unknown = sequence - received_last;
            prop_assert_eq!(counted, lost - unknown);
        }

        /// Any headers at all, from any publishers: no panic, and a scan is `Next` only when
        /// its sequence is above the previous one of the same publisher.
        #[test]
        fn arbitrary_headers_never_panic(
            events in proptest::collection::vec((0u8..3, any::<u64>()), 1..300),
        ) {
            let mut s = Sequences::new();
            let mut previous: Option<(u8, u64)> = None;
            for (publisher, sequence) in events {
                let order = s.place(publisher, sequence);
                match previous {
                    Some((p, q)) if p == publisher => {
                        prop_assert_eq!(order == Order::Backwards, sequence <= q);
                    }
                    _ => prop_assert_eq!(order, Order::NewPublisher),
                }
                previous = Some((publisher, sequence));
            }
        }
    }
}
