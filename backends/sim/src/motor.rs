//! One wheel's drive: a first-order motor with Coulomb friction, solved exactly over a time step.
//!
//! The drive pushes the wheel toward `ω_full · u`; friction `f` (a fraction of full drive) pushes
//! against the direction the wheel *turns*, and holds a wheel at rest unless `|u| > f`:
//!
//! ```text
//! τ dω/dt = ω_full · (u − f · sign(ω)) − ω     while ω ≠ 0
//! ```
//!
//! While the wheel turns the commanded way its target is `ω_full · sign(u) · (|u| − f)`. Because
//! friction opposes motion rather than the command, a wheel that is braked or let coast reaches
//! exactly zero in finite time and stays there, as a real geared drive does; the solution is a
//! piecewise exponential, split where the speed crosses zero.

/// Speed below which a wheel whose drive balances its friction exactly counts as stopped (the
/// exponential would otherwise only approach zero and the world would never come to rest).
const SNAP_RAD_S: f64 = 1e-9;

/// A wheel's motion state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub(crate) struct WheelState {
    /// Cumulative wheel angle since the start, radians, positive forward.
    pub angle_rad: f64,
    pub speed_rad_s: f64,
}

/// The constants of one drive.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Motor {
    /// Wheel speed at full command with no friction.
    pub full_speed_rad_s: f64,
    pub time_constant_s: f64,
}

/// `e^{−dt/τ}` and `e^{−dt/τ} − 1` for the world's full sub-step, computed once: nearly every
/// sub-step has that length, and these two calls were a tenth of the simulator's time. Using the
/// cached values gives bit-identical results (the same function of the same inputs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct StepDecay {
    dt: f64,
    exp: f64,
    exp_m1: f64,
}

impl StepDecay {
    /// No cached step: every length is computed.
    pub const NONE: StepDecay = StepDecay {
        dt: f64::NAN,
        exp: f64::NAN,
        exp_m1: f64::NAN,
    };

    pub fn new(motor: &Motor, dt: f64) -> Self {
        let x = -dt / motor.time_constant_s;
        StepDecay {
            dt,
            exp: x.exp(),
            exp_m1: x.exp_m1(),
        }
    }

    /// `(e^{−t/τ}, e^{−t/τ} − 1)`, from the cache when `t` is its step.
    fn at(&self, t: f64, tau: f64) -> (f64, f64) {
        if t == self.dt {
            (self.exp, self.exp_m1)
        } else {
            ((-t / tau).exp(), (-t / tau).exp_m1())
        }
    }
}

impl Motor {
    /// Whether a wheel at rest stays at rest under command `u` against friction `f`.
    pub fn holds(u: f64, f: f64) -> bool {
        u.abs() <= f
    }

    /// The wheel state after `dt` seconds under command `u` (already quantised) and friction `f`.
    pub fn advance(&self, wheel: WheelState, u: f64, f: f64, dt: f64) -> WheelState {
        self.advance_with(wheel, u, f, dt, &StepDecay::NONE)
    }

    /// When a turning wheel under `u` and `f` reaches zero speed, if its target lies beyond zero:
    /// where its speed has a kink (it stops, or starts the other way).
    pub fn zero_crossing(&self, wheel: WheelState, u: f64, f: f64) -> Option<f64> {
        if wheel.speed_rad_s == 0.0 {
            return None;
        }
        let target = self.full_speed_rad_s * (u - f * wheel.speed_rad_s.signum());
        (target * wheel.speed_rad_s < 0.0)
            .then(|| self.time_constant_s * (1.0 - wheel.speed_rad_s / target).ln())
    }

    /// As `advance`, with the decay of the usual step length precomputed.
    pub fn advance_with(
        &self,
        mut wheel: WheelState,
        u: f64,
        f: f64,
        mut dt: f64,
        decay: &StepDecay,
    ) -> WheelState {
        let tau = self.time_constant_s;
        // At most two pieces: coasting down to zero, then starting the other way (or sticking).
        for _ in 0..2 {
            let target = if wheel.speed_rad_s == 0.0 {
                if Self::holds(u, f) {
                    return wheel;
                }
                self.full_speed_rad_s * (u - f * u.signum())
            } else {
                self.full_speed_rad_s * (u - f * wheel.speed_rad_s.signum())
            };
            // Time to reach zero if the target lies beyond it: ω0 − (ω0 − ω*)(1 − e^{−t/τ}) = 0.
            let zero_at = if target * wheel.speed_rad_s < 0.0 {
                tau * (1.0 - wheel.speed_rad_s / target).ln()
            } else {
                f64::INFINITY
            };
            if zero_at < dt {
                wheel.angle_rad += exponential_integral(wheel.speed_rad_s, target, tau, zero_at);
                wheel.speed_rad_s = 0.0;
                dt -= zero_at;
                continue;
            }
            let (exp, exp_m1) = decay.at(dt, tau);
            wheel.angle_rad += target * dt - (wheel.speed_rad_s - target) * tau * exp_m1;
            wheel.speed_rad_s = target + (wheel.speed_rad_s - target) * exp;
            if target == 0.0 && wheel.speed_rad_s.abs() < SNAP_RAD_S {
                wheel.speed_rad_s = 0.0;
            }
            return wheel;
        }
        wheel
    }
}

/// ∫₀ᵗ ω(s) ds for ω(s) = ω* + (ω0 − ω*)·e^{−s/τ}.
fn exponential_integral(omega0: f64, target: f64, tau: f64, t: f64) -> f64 {
    target * t - (omega0 - target) * tau * (-t / tau).exp_m1()
}

#[cfg(test)]
mod tests {
    use super::*;

    const MOTOR: Motor = Motor {
        full_speed_rad_s: 10.0,
        time_constant_s: 0.08,
    };

    fn run(mut wheel: WheelState, u: f64, f: f64, seconds: f64, dt: f64) -> WheelState {
        for _ in 0..(seconds / dt).round() as usize {
            wheel = MOTOR.advance(wheel, u, f, dt);
        }
        wheel
    }

    #[test]
    fn reaches_target_speed_with_its_time_constant() {
        let one_tau = run(WheelState::default(), 0.5, 0.02, 0.08, 0.002);
        let target = 10.0 * 0.48;
        assert!((one_tau.speed_rad_s - target * (1.0 - (-1.0_f64).exp())).abs() < 1e-9);
        let five_tau = run(one_tau, 0.5, 0.02, 0.32, 0.002);
        assert!((five_tau.speed_rad_s - target).abs() < 0.01 * target);
        assert!(five_tau.speed_rad_s < target);
    }

    #[test]
    fn step_size_does_not_change_the_exact_solution() {
        let fine = run(WheelState::default(), 0.7, 0.05, 0.4, 0.001);
        let coarse = run(WheelState::default(), 0.7, 0.05, 0.4, 0.02);
        assert!((fine.angle_rad - coarse.angle_rad).abs() < 1e-9);
        assert!((fine.speed_rad_s - coarse.speed_rad_s).abs() < 1e-9);
    }

    #[test]
    fn coasting_with_friction_stops_exactly_and_stays() {
        let moving = WheelState {
            angle_rad: 0.0,
            speed_rad_s: 5.0,
        };
        let stopped = run(moving, 0.0, 0.02, 2.0, 0.002);
        assert_eq!(stopped.speed_rad_s, 0.0);
        let later = run(stopped, 0.0, 0.02, 1.0, 0.002);
        assert_eq!(later, stopped);
        // Coasting distance: τ·(ω0 − ω_full f·ln(1 + ω0/(ω_full f))) from the exact solution.
        let expected = 0.08 * (5.0 - 0.2 * (1.0 + 5.0 / 0.2_f64).ln());
        assert!((stopped.angle_rad - expected).abs() < 1e-9);
    }

    #[test]
    fn reversing_crosses_zero_and_runs_backward() {
        let forward = WheelState {
            angle_rad: 0.0,
            speed_rad_s: 4.0,
        };
        let back = run(forward, -0.5, 0.02, 1.0, 0.02);
        assert!((back.speed_rad_s + 4.8).abs() < 1e-3);
        assert!(Motor::holds(0.02, 0.02) && !Motor::holds(-0.03, 0.02));
    }
}
