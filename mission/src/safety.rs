//! The latched fault as the mission store keeps it, and back: an emergency stop keeps its
//! reason, any other fault its text, so the restored fault reads as it did before the restart.

use crate::store::{Held, Hold};
use bedside_runtime::actors::Fault;

/// How `fault` is stored: which latch, and its text.
pub fn stored_latch(fault: &Fault) -> (Hold, String) {
    match fault {
        Fault::EmergencyStop { reason } => (Hold::EmergencyStop, reason.clone()),
        // Restored and latched again: the original text, not "… (latched before the restart)"
        // once more with every restart.
        Fault::BeforeRestart { text } => (Hold::Fault, text.clone()),
        other => (Hold::Fault, other.to_string()),
    }
}

/// The fault to latch at start from what the store held (`None`: nothing was latched).
pub fn restored_fault(held: &[Held]) -> Option<Fault> {
    held.iter().find_map(|h| match h.hold {
        Hold::EmergencyStop => Some(Fault::EmergencyStop {
            reason: h.reason.clone(),
        }),
        Hold::Fault => Some(Fault::BeforeRestart {
            text: h.reason.clone(),
        }),
        Hold::OperatorPause | Hold::FailurePause => None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_latch_reads_the_same_after_any_number_of_restarts() {
        let estop = Fault::EmergencyStop {
            reason: "nurse".into(),
        };
        let stale = Fault::StaleSamples { age_ms: 151 };
        for fault in [estop.clone(), stale] {
            let (hold, text) = stored_latch(&fault);
            let held = [Held {
                hold,
                reason: text.clone(),
                since_ms: 0,
            }];
            let restored = restored_fault(&held).unwrap();
            assert_eq!(stored_latch(&restored), (hold, text));
        }
        let (hold, _) = stored_latch(&estop);
        let held = [Held {
            hold,
            reason: "nurse".into(),
            since_ms: 0,
        }];
        assert_eq!(
            restored_fault(&held),
            Some(estop),
            "an e-stop stays an e-stop"
        );
    }
}
