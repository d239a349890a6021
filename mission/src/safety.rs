//! The stops an older mission database kept in its `safety` table (schema 2), as the motion
//! authority holds them now. Read once, when a database that has them first meets a stops file
//! ([`crate::stop_file`]): the stops move there and the rows are cleared.

use crate::store::{Held, Hold};
use bedside_runtime::authority::{DurableStops, Latch};

/// The stops the `safety` rows held: an e-stop, another latched fault (a protective stop), and a
/// pause (an operator's, or a failure's — both are lifted by a resume now).
pub fn legacy_stops(held: &[Held]) -> DurableStops {
    let latch = |h: &Held| Latch {
        reason: h.reason.clone(),
        by: "the mission database (before an upgrade)".into(),
        since_ms: h.since_ms,
    };
    let find = |holds: &[Hold]| held.iter().find(|h| holds.contains(&h.hold)).map(latch);
    DurableStops {
        estop: find(&[Hold::EmergencyStop]),
        protective: find(&[Hold::Fault]),
        pause: find(&[Hold::OperatorPause, Hold::FailurePause]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_stored_hold_becomes_the_stop_that_holds_the_same_way() {
        let held = |hold, reason: &str| Held {
            hold,
            reason: reason.into(),
            since_ms: 5,
        };
        let stops = legacy_stops(&[
            held(Hold::EmergencyStop, "nurse"),
            held(Hold::Fault, "bumper closed"),
            held(Hold::FailurePause, "mission 3 failed"),
        ]);
        assert_eq!(stops.estop.unwrap().reason, "nurse");
        assert_eq!(stops.protective.unwrap().reason, "bumper closed");
        assert_eq!(stops.pause.unwrap().reason, "mission 3 failed");
        assert!(legacy_stops(&[]).is_empty());
    }
}
