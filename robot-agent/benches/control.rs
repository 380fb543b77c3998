//! Control-step benchmark: one `Controller::step` for each law, on a chain mid-turn.
//! Goal: under 200 ns on one core of the 2-core development machine.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Isometry2;
use robot_agent::control::controller::{Controller, Strategy};
use robot_agent::control::desired::DesiredModel;
use robot_agent::control::follower::Law;
use robot_agent::control::kinematics::Twist;
use robot_agent::params::Params;
use robot_agent::plant::{self, PlantKind};
use std::hint::black_box;

fn control_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("control_step");
    for modules in [2, 8] {
        for law in [Law::Paper, Law::Feedforward, Law::Path] {
            let params = Params {
                modules,
                ..Params::default()
            };
            let strategy = Strategy {
                law,
                desired: DesiredModel::Exact,
                shaping: true,
                anti_windup: None,
            };
            let mut controller = Controller::new(&params, strategy, Isometry2::identity(), 0.1)
                .expect("valid parameters");
            // Drive into a turn so the readings, the path histories and the PIDs are realistic.
            let mut drive = plant::build(PlantKind::Kinematic, &params, 0.1);
            let turn = Twist::new(0.1, 0.1);
            for _ in 0..800 {
                let out = controller.step(turn, drive.reading(), 0.01);
                drive.step(out.wheels(), 0.01).expect("valid setpoints");
            }
            let reading = drive.reading().clone();
            group.bench_function(format!("{law:?}/{modules}_modules").to_lowercase(), |b| {
                b.iter(|| {
                    let out = controller.step(black_box(turn), black_box(&reading), 0.01);
                    black_box(out.wheels[0]);
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, control_step);
criterion_main!(benches);
