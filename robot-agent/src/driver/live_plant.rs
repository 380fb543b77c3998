//! [`LivePlant`]: a simulated plant that keeps pace with the wall clock, the drive of
//! `robot-agent run --sim`.
//!
//! A simulated plant moves only when it is stepped, by the `dt_s` it is given. The control loop
//! gives it one control period per tick, so a tick the loop drops (a busy machine stalls the
//! thread longer than a period; the loop then starts again from now rather than racing) is
//! time the simulated robot never lives: it falls behind the clock that stamps its states, and
//! its live path runs slow. A real robot does not wait: its motors hold the last setpoints
//! until the next ones come, and so does the emulated MCU, which steps its plant by the real
//! time elapsed.
//!
//! So before each step this drive looks at how far the plant's time is behind the clock. More
//! than half a period behind, it first advances the plant over the gap with the setpoints it
//! held, then takes the tick's step as usual. On time (the loop's ordinary wake-up jitter of
//! microseconds), every step is exactly the period it was given, as in the headless simulator.
//! A gap longer than [`MAX_CATCH_UP_S`] (a suspended process) is caught up only that far: the
//! robot loses the rest rather than jumping.

use crate::params::MAX_MODULES;
use crate::plant::{Drive, DriveError, Reading, Truth, check_setpoints};
use control::kinematics::WheelPair;
use std::time::{Duration, Instant};

/// The longest gap caught up at once, s: the motor controller's watchdog time. A real robot's
/// MCU stops the wheels after that long without setpoints, so the held ones stand no longer.
pub const MAX_CATCH_UP_S: f64 = super::emulator::WATCHDOG.as_secs_f64();

/// A simulated plant stepped in real time: see the module's documentation.
pub struct LivePlant {
    plant: Box<dyn Drive>,
    /// The setpoints of the last step, held over a gap.
    held: [WheelPair; MAX_MODULES],
    /// The instant the plant's simulated time has reached (`None` before the first step).
    covered_until: Option<Instant>,
    /// Simulated time caught up over gaps since the start, s.
    caught_up_s: f64,
}

impl LivePlant {
    /// `plant`, to be stepped in real time.
    pub fn new(plant: Box<dyn Drive>) -> Self {
        Self {
            plant,
            held: [WheelPair::default(); MAX_MODULES],
            covered_until: None,
            caught_up_s: 0.0,
        }
    }

    /// Simulated time advanced over gaps so far, s (zero while the loop keeps its deadlines).
    pub fn caught_up_s(&self) -> f64 {
        self.caught_up_s
    }

    /// [`Drive::step`] at the instant `now`.
    pub fn step_at(
        &mut self,
        now: Instant,
        setpoints: &[WheelPair],
        dt_s: f64,
    ) -> Result<(), DriveError> {
        let n = self.plant.modules();
        if let Err(refused) = check_setpoints(setpoints, n) {
            // A drive that refuses stops the wheels (see `Drive::step`): a gap that follows is
            // lived at zero, not at the setpoints before the refusal.
            self.held = [WheelPair::default(); MAX_MODULES];
            return Err(refused);
        }
        if !(dt_s.is_finite() && dt_s >= 0.0) {
            return Err(DriveError::Step(format!(
                "dt_s must be finite and >= 0, got {dt_s}"
            )));
        }
        let mut covered = self.covered_until.unwrap_or(now);
        let behind_s = now.saturating_duration_since(covered).as_secs_f64();
        if behind_s > dt_s / 2.0 {
            let gap_s = behind_s.min(MAX_CATCH_UP_S);
            self.plant.step(&self.held[..n], gap_s)?;
            self.caught_up_s += gap_s;
            covered = now;
        }
        self.plant.step(setpoints, dt_s)?;
        self.held[..n].copy_from_slice(setpoints);
        self.covered_until = Some(covered + Duration::from_secs_f64(dt_s));
        Ok(())
    }
}

impl Drive for LivePlant {
    fn modules(&self) -> usize {
        self.plant.modules()
    }

    fn step(&mut self, setpoints: &[WheelPair], dt_s: f64) -> Result<(), DriveError> {
        self.step_at(Instant::now(), setpoints, dt_s)
    }

    fn reading(&self) -> &Reading {
        self.plant.reading()
    }

    fn truth(&self) -> Option<&Truth> {
        self.plant.truth()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::Params;
    use crate::plant::{PlantKind, build};

    const DT_S: f64 = 0.01;

    fn live() -> LivePlant {
        LivePlant::new(build(PlantKind::Kinematic, &Params::default(), 0.0))
    }

    fn time_s(p: &LivePlant) -> f64 {
        p.truth().map(|t| t.time_s).unwrap_or(f64::NAN)
    }

    fn forward() -> [WheelPair; 2] {
        [WheelPair {
            right: 2.0,
            left: 2.0,
        }; 2]
    }

    #[test]
    fn ticks_on_time_step_exactly_their_period() {
        let mut p = live();
        let t0 = Instant::now();
        for k in 0..100u32 {
            // Wake-up jitter of up to 0.2 ms either side of each deadline.
            let jitter = Duration::from_micros(u64::from(k % 3) * 100);
            let at = t0 + Duration::from_millis(10 * u64::from(k)) + jitter;
            p.step_at(at, &forward(), DT_S).expect("step");
        }
        assert!((time_s(&p) - 100.0 * DT_S).abs() < 1e-9, "{}", time_s(&p));
        assert_eq!(p.caught_up_s(), 0.0);
    }

    #[test]
    fn dropped_ticks_are_lived_with_the_held_setpoints() {
        let mut p = live();
        let t0 = Instant::now();
        p.step_at(t0, &forward(), DT_S).expect("step");
        // The loop stalls for 30 ms past the next deadline (three ticks lost), then goes on
        // from the instant it woke.
        let woke = t0 + Duration::from_millis(40);
        p.step_at(woke, &[WheelPair::default(); 2], DT_S)
            .expect("step");
        assert!((p.caught_up_s() - 0.03).abs() < 1e-9, "{}", p.caught_up_s());
        assert!((time_s(&p) - 0.05).abs() < 1e-9, "{}", time_s(&p));
        // The gap was driven at the held setpoints, then the tick's zero command for its
        // period: exactly what a plant stepped so by hand does.
        let mut reference = build(PlantKind::Kinematic, &Params::default(), 0.0);
        reference.step(&forward(), 0.04).expect("step");
        reference
            .step(&[WheelPair::default(); 2], DT_S)
            .expect("step");
        let (got, want) = (p.reading(), reference.reading());
        for (g, w) in got.wheel_rad_s.iter().zip(&want.wheel_rad_s) {
            assert!((g.right - w.right).abs() < 1e-9 && (g.left - w.left).abs() < 1e-9);
        }
        assert!((got.joint_rad[0] - want.joint_rad[0]).abs() < 1e-9);
        assert!(got.wheel_rad_s[0].right > 0.5, "{got:?}");
        // Back on schedule: no more catching up.
        p.step_at(woke + Duration::from_millis(10), &forward(), DT_S)
            .expect("step");
        assert!((p.caught_up_s() - 0.03).abs() < 1e-9);
    }

    #[test]
    fn a_long_stall_is_caught_up_only_so_far() {
        let mut p = live();
        let t0 = Instant::now();
        p.step_at(t0, &forward(), DT_S).expect("step");
        p.step_at(t0 + Duration::from_secs(3), &forward(), DT_S)
            .expect("step");
        assert_eq!(p.caught_up_s(), MAX_CATCH_UP_S);
        assert!((time_s(&p) - (2.0 * DT_S + MAX_CATCH_UP_S)).abs() < 1e-9);
    }

    #[test]
    fn bad_setpoints_change_nothing() {
        let mut p = live();
        let t0 = Instant::now();
        p.step_at(t0, &forward(), DT_S).expect("step");
        let nan = [WheelPair {
            right: f64::NAN,
            left: 0.0,
        }; 2];
        let later = t0 + Duration::from_millis(50);
        assert!(p.step_at(later, &nan, DT_S).is_err());
        assert!(p.step_at(later, &forward()[..1], DT_S).is_err());
        assert!(p.step_at(later, &forward(), f64::NAN).is_err());
        assert!((time_s(&p) - DT_S).abs() < 1e-9);
        assert_eq!(p.caught_up_s(), 0.0);
        // The refused ticks counted as commanded zero: the next step lives their time at rest.
        p.step_at(later + Duration::from_millis(10), &forward(), DT_S)
            .expect("step");
        let mut reference = build(PlantKind::Kinematic, &Params::default(), 0.0);
        reference.step(&forward(), DT_S).expect("step");
        reference
            .step(&[WheelPair::default(); 2], 0.05)
            .expect("step");
        reference.step(&forward(), DT_S).expect("step");
        let (got, want) = (p.truth().expect("truth"), reference.truth().expect("truth"));
        assert!(
            (got.time_s - want.time_s).abs() < 1e-9,
            "{} {}",
            got.time_s,
            want.time_s
        );
        let (g, w) = (got.poses[0].translation, want.poses[0].translation);
        assert!(
            (g.x - w.x).abs() < 1e-9,
            "front at {} instead of {}",
            g.x,
            w.x
        );
    }
}
