//! Behaviour of the dynamic plant: steady motion, top speed, the supply limit, energy, end stops,
//! chain geometry, wheel slip, convergence in the step size, and an allocation-free step.

use robot_agent::control::kinematics::{
    Twist, WheelPair, follower_pose, trailer_speed_m_s, trailer_turn_rate_rad_s, twist_from_wheels,
    wheels_from_twist,
};
use robot_agent::params::Params;
use robot_agent::plant::Drive;
use robot_agent::plant::dynamic::{DEFAULT_STEP_S, DynamicPlant};

// Every allocation inside `assert_no_alloc(..)` aborts this test binary. The checking
// allocator exists only with debug assertions (the crate's default `disable_release`).
#[cfg(debug_assertions)]
#[global_allocator]
static ALLOCATOR: assert_no_alloc::AllocDisabler = assert_no_alloc::AllocDisabler;

/// The control period the agent steps the plant with, s.
const CONTROL_DT_S: f64 = 0.01;

fn pair(right: f64, left: f64) -> WheelPair {
    WheelPair { right, left }
}

fn truth(plant: &DynamicPlant) -> &robot_agent::plant::Truth {
    plant.truth().expect("a simulated plant has a truth")
}

/// Runs `plant` for `duration_s` with the setpoints of `setpoints(t)`, calling `check` after
/// every step of `dt_s`.
fn run(
    plant: &mut DynamicPlant,
    duration_s: f64,
    dt_s: f64,
    setpoints: impl Fn(f64) -> Vec<WheelPair>,
    mut check: impl FnMut(&DynamicPlant),
) {
    let steps = (duration_s / dt_s).round() as usize;
    for n in 0..steps {
        let t = n as f64 * dt_s;
        plant.step(&setpoints(t), dt_s).expect("plant steps");
        check(plant);
    }
}

#[test]
fn equal_setpoints_at_the_initial_speed_keep_steady_straight_motion() {
    // 8 cm/s is 0.08 / 0.0508 = 1.5748 rad/s on every wheel; the plant starts in exactly that
    // steady state (speed-loop integral at the no-load voltage), so nothing may move for 10 s.
    let params = Params::default();
    let speed = 0.08;
    let w = speed / params.geometry.wheel_radius_m;
    let mut plant = DynamicPlant::new(&params, speed);
    let mut worst: f64 = 0.0;
    run(
        &mut plant,
        10.0,
        CONTROL_DT_S,
        |_| vec![pair(w, w); 2],
        |p| {
            for twist in &truth(p).twists {
                worst = worst
                    .max((twist.v_m_s - speed).abs())
                    .max(twist.omega_rad_s.abs());
            }
        },
    );
    assert!(worst < 1e-6, "speed deviated by {worst}");
    let t = truth(&plant);
    assert!((t.time_s - 10.0).abs() < 1e-12);
    assert!(
        (t.poses[0].translation.x - 0.8).abs() < 1e-6,
        "{}",
        t.poses[0].translation.x
    );
    assert!(t.poses[0].translation.y.abs() < 1e-9 && t.poses[1].translation.y.abs() < 1e-9);
}

#[test]
fn battery_energy_of_steady_motion_is_voltage_times_current() {
    // Steady at 1.5748 rad/s: each wheel needs N K_T i = b w, i = 0.01 * 1.5748 / 2.6624 =
    // 5.915 mA, at V = R i + N K_V w = 4.1926 V. Four motors for 10 s: 4 * V * i * 10 = 0.9920 J.
    let params = Params::default();
    let speed = 0.08;
    let w = speed / params.geometry.wheel_radius_m;
    let m = &params.motor;
    let i = m.wheel_friction_n_m_s_rad * w / (m.gear_ratio * m.torque_constant_n_m_a);
    let v = m.resistance_ohm * i + m.gear_ratio * m.back_emf_v_s_rad * w;
    let mut plant = DynamicPlant::new(&params, speed);
    run(
        &mut plant,
        10.0,
        CONTROL_DT_S,
        |_| vec![pair(w, w); 2],
        |_| {},
    );
    let energy = truth(&plant)
        .battery_energy_j
        .expect("the dynamic plant models the battery");
    assert!(
        (energy - 4.0 * v * i * 10.0).abs() < 1e-6,
        "{energy} J vs {}",
        4.0 * v * i * 10.0
    );
    let current = plant.reading().motor_current_a[1].left;
    assert!((current - i).abs() < 1e-9, "{current} A");
}

#[test]
fn no_load_top_speed_is_the_motor_limit() {
    // Setpoints of 20 rad/s are far beyond reach, so every speed loop saturates at 14.8 V and the
    // wheels settle where N K_T i = b w and V = R i + N K_V w: w = V / (N K_V + R b / (N K_T))
    // = 14.8 / (2.6624 + 0.0057466) = 5.5468 rad/s. The hull resists nothing, so the slip and the
    // traction vanish there and the robot rolls at 5.5468 * 0.0508 = 0.2818 m/s. The mechanical
    // time constant is about 52 ms; 3 s is ample.
    let params = Params::default();
    let top_wheel = params.motor.no_load_wheel_speed_rad_s();
    let top_speed = top_wheel * params.geometry.wheel_radius_m;
    let mut plant = DynamicPlant::new(&params, 0.0);
    run(
        &mut plant,
        3.0,
        CONTROL_DT_S,
        |_| vec![pair(20.0, 20.0); 2],
        |_| {},
    );
    for wheels in &plant.reading().wheel_rad_s {
        for w in [wheels.right, wheels.left] {
            assert!(
                (w / top_wheel - 1.0).abs() < 0.01,
                "wheel {w} rad/s vs {top_wheel}"
            );
        }
    }
    for twist in &truth(&plant).twists {
        assert!(
            (twist.v_m_s / top_speed - 1.0).abs() < 0.01,
            "{} m/s vs {top_speed}",
            twist.v_m_s
        );
    }
    assert!((0.27..0.29).contains(&top_speed));
    assert_eq!(plant.diagnostics().voltage_v[0].right, 14.8);
}

#[test]
fn speed_loop_output_never_exceeds_the_supply() {
    // Full reversals between +20 and -20 rad/s and a hard differential demand every 0.5 s would
    // ask for far more than 14.8 V (Kp = 4.6 V per rad/s of error); check every internal step.
    let params = Params::default();
    let supply = params.motor.supply_v;
    let mut plant = DynamicPlant::new(&params, 0.1);
    let mut peak: f64 = 0.0;
    let setpoints = |t: f64| match (t / 0.5) as usize % 3 {
        0 => vec![pair(20.0, 20.0); 2],
        1 => vec![pair(-20.0, -20.0); 2],
        _ => vec![pair(20.0, -20.0), pair(-20.0, 20.0)],
    };
    let h = plant.step_s();
    run(&mut plant, 3.0, h, setpoints, |p| {
        for v in &p.diagnostics().voltage_v {
            peak = peak.max(v.right.abs()).max(v.left.abs());
        }
    });
    assert!(peak <= supply, "peak {peak} V");
    assert!(
        peak == supply,
        "the demand should have saturated the loop, peak {peak} V"
    );
}

#[test]
fn kinetic_energy_never_increases_with_the_supply_off() {
    // Supply off: terminals at 0 V (windings shorted, braking the wheels), no speed loop. From a
    // violent start (front spinning at +2 rad/s while the rear spins at -2 rad/s, so the joint,
    // started 0.085 rad from its stop, hits the stop within about 21 ms; sideways motion; every
    // wheel mismatched with the ground), friction, slip, the shorted windings, the sticking
    // projections and the stop impact can only remove energy, whatever the contact states are
    // doing. Checked step by step for 3 s, on 2 and 3 modules.
    for modules in [2, 3] {
        let params = Params {
            modules,
            ..Params::default()
        };
        let mut plant = DynamicPlant::new(&params, 0.0);
        plant.set_supply_enabled(false);
        let mut q = vec![0.0; modules + 2];
        q[3] = -0.7; // joint 0 at +0.7 rad, stop at 0.785
        plant.set_coordinates(&q).expect("within the stops");
        let mut q_dot = vec![0.25, -0.15, 2.0, -2.0];
        q_dot.resize(modules + 2, 1.0);
        // The heavy wheels (reflected rotors) carry the spins: r_w (6.5 + 5.5) / w = 2.26 rad/s,
        // counter-clockwise on even modules, clockwise on odd ones, with 0.5 rad/s of mean
        // wheel speed against the body's 0.25 m/s.
        let wheels: Vec<WheelPair> = (0..modules)
            .map(|k| {
                if k % 2 == 0 {
                    pair(6.5, -5.5)
                } else {
                    pair(-5.5, 6.5)
                }
            })
            .collect();
        plant.set_velocities(&q_dot, &wheels).expect("valid state");
        let initial = plant.kinetic_energy_j();
        let mut previous = initial;
        let mut worst_rise: f64 = f64::NEG_INFINITY;
        let mut hit_stop = false;
        let mut slid = false;
        let h = plant.step_s();
        run(
            &mut plant,
            3.0,
            h,
            |_| vec![pair(0.0, 0.0); modules],
            |p| {
                let energy = p.kinetic_energy_j();
                worst_rise = worst_rise.max(energy - previous);
                previous = energy;
                hit_stop |= truth(p).joint_at_stop.iter().any(|&s| s);
                slid |= p.diagnostics().sliding.iter().any(|&s| s);
            },
        );
        assert!(
            worst_rise <= 1e-9,
            "{modules} modules: energy rose by {worst_rise} J in a step"
        );
        assert!(
            hit_stop && slid,
            "{modules} modules: the start should hit the stop and slide"
        );
        // Not vacuous: the start holds joules (mostly the reflected rotors, 0.24 kg m^2 each), and
        // shorted motors brake a wheel with a time constant of about 52 ms.
        assert!(
            initial > 1.0 && previous < 1e-6 * initial,
            "{initial} J -> {previous} J"
        );
    }
}

#[test]
fn a_chain_free_of_friction_keeps_its_energy() {
    // With (almost) no grip, lateral friction 1 nN and traction 1 nN, the chain floats: a
    // straight chain spinning at 1.5 rad/s while drifting is a relative equilibrium of the free
    // two-body pendulum (the joint force acts along the chain), so the joint stays straight and
    // the kinetic energy is constant: 0.2266 J, with the front centre at (0.1, 0.05) m/s, the
    // rear's at (0.1, 0.05 - 0.2581 * 1.5) m/s, and both modules turning at 1.5 rad/s. The
    // velocity-product forces are what keeps it so: symplectic Euler holds the energy to O(h)
    // without drift, while a wrong sign or size of the centripetal terms would fling the rear
    // out or in and pump energy in or out within a second.
    let mut params = Params::default();
    params.contact.lateral_friction_limit_n = 1e-9;
    params.contact.wheel_traction_max_n = 1e-9;
    // At 1 ms, where the O(h) energy error of symplectic Euler stays under 0.1% (the test is
    // about the centripetal terms, not the default step).
    let mut plant = DynamicPlant::with_step(&params, 0.0, 1e-3);
    plant.set_supply_enabled(false);
    plant
        .set_velocities(&[0.1, 0.05, 1.5, 1.5], &[pair(0.0, 0.0); 2])
        .expect("valid state");
    let initial = plant.kinetic_energy_j();
    let mut worst: f64 = 0.0;
    let h = plant.step_s();
    run(
        &mut plant,
        4.0,
        h,
        |_| vec![pair(0.0, 0.0); 2],
        |p| {
            worst = worst.max((p.kinetic_energy_j() / initial - 1.0).abs());
        },
    );
    assert!(worst < 1e-3, "energy changed by {worst} of {initial} J");
    assert!(
        plant.reading().joint_rad[0].abs() < 1e-3,
        "joint bent to {}",
        plant.reading().joint_rad[0]
    );
    // It turned about 6 rad: the test exercised the rotation.
    assert!(
        (plant.coordinates()[2] - 6.0).abs() < 0.1,
        "{}",
        plant.coordinates()[2]
    );
}

#[test]
fn joint_stays_within_its_stop_and_the_chain_stays_rigid() {
    // Front straight at 1.5 rad/s; the rear spins in place counter-clockwise at full command
    // (+6/-6 rad/s), so its heading runs ahead and the joint angle theta_0 - theta_1 goes to the
    // lower stop and is held there, then the command reverses and it swings to the upper stop.
    let params = Params::default();
    let limit = params.limits.joint_max_rad;
    let mut plant = DynamicPlant::new(&params, 0.0);
    let mut worst_excess: f64 = f64::NEG_INFINITY;
    let mut worst_geometry: f64 = 0.0;
    let (mut lower, mut upper) = (false, false);
    let setpoints = |t: f64| {
        let spin = if t < 2.0 { 6.0 } else { -6.0 };
        vec![pair(1.5, 1.5), pair(spin, -spin)]
    };
    run(&mut plant, 4.0, CONTROL_DT_S, setpoints, |p| {
        let phi = p.reading().joint_rad[0];
        worst_excess = worst_excess.max(phi.abs() - limit);
        let at_stop = truth(p).joint_at_stop[0];
        lower |= at_stop && phi < 0.0;
        upper |= at_stop && phi > 0.0;
        let poses = &truth(p).poses;
        let expected = follower_pose(&poses[0], poses[1].rotation.angle(), &params.geometry);
        worst_geometry =
            worst_geometry.max((expected.translation.vector - poses[1].translation.vector).norm());
    });
    assert!(
        worst_excess <= 1e-12,
        "joint passed its stop by {worst_excess} rad"
    );
    assert!(lower && upper, "the rear should be driven onto both stops");
    assert!(
        worst_geometry <= 1e-12,
        "rear pose off the chain by {worst_geometry} m"
    );
}

#[test]
fn longer_chains_stay_rigid_and_within_their_stops() {
    // Four modules, the rear ones each steering another way; the centres must stay on the chain
    // (corrected Eq. 2 from each module to the next) and every joint within its stop.
    let params = Params {
        modules: 4,
        ..Params::default()
    };
    let limit = params.limits.joint_max_rad;
    let mut plant = DynamicPlant::new(&params, 0.1);
    let setpoints = |t: f64| {
        let s = if t < 1.5 { 1.0 } else { -1.0 };
        vec![
            pair(2.5, 1.5),
            pair(2.0 + 3.0 * s, 2.0 - 3.0 * s),
            pair(2.0, 2.0),
            pair(2.0 - 3.0 * s, 2.0 + 3.0 * s),
        ]
    };
    run(&mut plant, 3.0, CONTROL_DT_S, setpoints, |p| {
        let poses = &truth(p).poses;
        for k in 1..4 {
            let expected =
                follower_pose(&poses[k - 1], poses[k].rotation.angle(), &params.geometry);
            assert!((expected.translation.vector - poses[k].translation.vector).norm() < 1e-12);
        }
        for phi in &p.reading().joint_rad {
            assert!(phi.abs() <= limit + 1e-12);
        }
    });
}

#[test]
fn rear_wheels_fighting_the_chain_slip() {
    // Front rolling straight at 3 rad/s (15 cm/s); the rear commanded to turn hard left
    // (6 / 0 rad/s, a 0.57 rad/s turn in place of the straight line the chain allows). Four
    // wheels on two headings cannot all roll: the rear pushes the joint sideways. The lateral
    // force the joint needs to hold the rear's turn back, or the rear wheels' mismatch with the
    // chain, must exceed the contact: at least one wheel's traction saturates near 45 N, or a
    // module slides sideways at more than 1 mm/s.
    let params = Params::default();
    let f_max = params.contact.wheel_traction_max_n;
    let mut plant = DynamicPlant::new(&params, 0.15);
    let mut peak_traction: f64 = 0.0;
    let mut peak_slide: f64 = 0.0;
    let mut peak_slip: f64 = 0.0;
    run(
        &mut plant,
        2.0,
        CONTROL_DT_S,
        |_| vec![pair(3.0, 3.0), pair(6.0, 0.0)],
        |p| {
            let d = p.diagnostics();
            for k in 0..2 {
                peak_traction = peak_traction
                    .max(d.traction_n[k].right.abs())
                    .max(d.traction_n[k].left.abs());
                peak_slip = peak_slip
                    .max(d.slip_m_s[k].right.abs())
                    .max(d.slip_m_s[k].left.abs());
                peak_slide = peak_slide.max(truth(p).lateral_slip_m_s[k].abs());
            }
        },
    );
    println!(
        "peak traction {peak_traction} N, wheel slip {peak_slip} m/s, lateral slide {peak_slide} m/s"
    );
    assert!(
        peak_traction > 0.9 * f_max || peak_slide > 1e-3,
        "no slip: {peak_traction} N, {peak_slide} m/s"
    );
    // The rear wheels slip well past the linear band (F_max / c = 1 cm/s).
    assert!(peak_slip > 0.01, "{peak_slip} m/s");
}

#[test]
fn rear_commanded_what_the_chain_requires_rolls_without_slip() {
    // Over-actuation (docs/paper.md, Errata): four wheels can all roll only if the rear is
    // commanded exactly what the chain requires. Command the front 1.9 / 1.25 rad/s
    // (v = 0.0508 * 1.575 = 0.08 m/s, omega = 0.0508 * 0.65 / 0.2692 = 0.12266 rad/s
    // counter-clockwise) and the rear the off-axle trailer twist for the measured joint angle.
    // Then the front turns left at its own wheels' rate (8 s: 0.981 rad), nothing slides and the
    // wheels slip by far less than the linear band.
    let params = Params::default();
    let g = params.geometry;
    let front = pair(1.9, 1.25);
    let front_twist = twist_from_wheels(front, &g);
    let mut plant = DynamicPlant::new(&params, 0.08);
    let mut worst_slide: f64 = 0.0;
    let mut worst_slip: f64 = 0.0;
    for n in 0..800 {
        let phi = plant.reading().joint_rad[0];
        let rear_twist = Twist::new(
            trailer_speed_m_s(front_twist, phi, &g),
            trailer_turn_rate_rad_s(front_twist, phi, &g),
        );
        plant
            .step(&[front, wheels_from_twist(rear_twist, &g)], CONTROL_DT_S)
            .expect("plant steps");
        if n > 50 {
            // After the 30 ms speed loops have followed the turn entry.
            let d = plant.diagnostics();
            for k in 0..2 {
                worst_slide = worst_slide.max(truth(&plant).lateral_slip_m_s[k].abs());
                worst_slip = worst_slip
                    .max(d.slip_m_s[k].right.abs())
                    .max(d.slip_m_s[k].left.abs());
            }
        }
    }
    let heading = truth(&plant).poses[0].rotation.angle();
    assert!(
        (heading - 8.0 * front_twist.omega_rad_s).abs() < 0.01,
        "front heading {heading} rad"
    );
    assert!(worst_slide < 1e-9, "slid at {worst_slide} m/s");
    assert!(worst_slip < 1e-3, "slipped at {worst_slip} m/s");
}

/// Final poses (x, y, theta per module) after 2 s straight and 8 s turning with the rear
/// commanded like the front (1.9 / 1.25 rad/s), with internal step `step_s`.
fn turn_run(step_s: f64) -> Vec<(f64, f64, f64)> {
    let params = Params::default();
    let mut plant = DynamicPlant::with_step(&params, 0.08, step_s);
    let straight = 0.08 / params.geometry.wheel_radius_m;
    let setpoints = |t: f64| {
        if t < 2.0 {
            vec![pair(straight, straight); 2]
        } else {
            vec![pair(1.9, 1.25); 2]
        }
    };
    run(&mut plant, 10.0, CONTROL_DT_S, setpoints, |_| {});
    truth(&plant)
        .poses
        .iter()
        .map(|p| (p.translation.x, p.translation.y, p.rotation.angle()))
        .collect()
}

/// Largest position (m) and heading (rad) difference between two pose sets.
fn pose_gap(a: &[(f64, f64, f64)], b: &[(f64, f64, f64)]) -> (f64, f64) {
    a.iter().zip(b).fold((0.0f64, 0.0f64), |(dp, dh), (p, q)| {
        (
            dp.max(((p.0 - q.0).powi(2) + (p.1 - q.1).powi(2)).sqrt()),
            dh.max((p.2 - q.2).abs()),
        )
    })
}

#[test]
fn halving_the_step_converges() {
    // A first-order scheme's error is C h, so |P(h) - P(h/2)| ~ C h / 2 and |P(h/2) - P(h/4)|
    // ~ C h / 4. Stated tolerance at the default step: 0.1 mm and 0.1 mrad over the 10 s run
    // (0.78 m of travel; measured 12 um and 7 urad), and the gap must shrink by at least a
    // quarter when the step is halved again (first order: it halves).
    let h = DEFAULT_STEP_S;
    let (coarse, medium, fine) = (turn_run(h), turn_run(h / 2.0), turn_run(h / 4.0));
    let (dp1, dh1) = pose_gap(&coarse, &medium);
    let (dp2, dh2) = pose_gap(&medium, &fine);
    println!("h vs h/2: {dp1:.3e} m, {dh1:.3e} rad; h/2 vs h/4: {dp2:.3e} m, {dh2:.3e} rad");
    assert!(dp1 < 1e-4 && dh1 < 1e-4, "h vs h/2: {dp1} m, {dh1} rad");
    assert!(
        dp2 < 0.75 * dp1 && dh2 < 0.75 * dh1,
        "no convergence: {dp1} -> {dp2} m, {dh1} -> {dh2} rad"
    );
    // The run is not trivial: the rear, commanded like the front, cannot follow the front's
    // arc (over-actuation, docs/paper.md, Errata), so it pushes the joint sideways and steers
    // the front clockwise, against the front's own wheels; the joint bends and the headings part.
    let (front, rear) = (fine[0], fine[1]);
    assert!(
        front.2 < -0.1 && (front.2 - rear.2).abs() > 0.01,
        "front {front:?}, rear {rear:?}"
    );
}

#[cfg(debug_assertions)]
#[test]
fn a_step_does_not_allocate() {
    let params = Params::default();
    let mut plant = DynamicPlant::new(&params, 0.1);
    let setpoints = [pair(2.5, 1.5), pair(6.0, -6.0)];
    for _ in 0..200 {
        assert_no_alloc::assert_no_alloc(|| plant.step(&setpoints, CONTROL_DT_S))
            .expect("plant steps");
    }
}

#[test]
fn wrong_setpoint_count_is_refused() {
    let mut plant = DynamicPlant::new(&Params::default(), 0.0);
    assert!(plant.step(&[pair(1.0, 1.0)], CONTROL_DT_S).is_err());
    assert!(
        plant
            .step(&[pair(1.0, f64::NAN), pair(1.0, 1.0)], CONTROL_DT_S)
            .is_err()
    );
    assert!(
        plant.set_coordinates(&[0.0, 0.0, 1.0, 0.0]).is_err(),
        "joint beyond its stop"
    );
}

#[test]
fn real_time_factor() {
    // Printed, not asserted (it depends on the machine and the profile).
    let params = Params::default();
    let mut plant = DynamicPlant::new(&params, 0.08);
    let simulated_s = 20.0;
    let start = std::time::Instant::now();
    run(
        &mut plant,
        simulated_s,
        CONTROL_DT_S,
        |t| {
            if t < 5.0 {
                vec![pair(1.575, 1.575); 2]
            } else {
                vec![pair(1.9, 1.25), pair(1.8, 1.35)]
            }
        },
        |_| {},
    );
    let wall_s = start.elapsed().as_secs_f64();
    println!(
        "dynamic plant, 2 modules, step {} ms: {simulated_s} s simulated in {wall_s:.4} s wall, {:.0}x real time",
        plant.step_s() * 1e3,
        simulated_s / wall_s
    );
}
