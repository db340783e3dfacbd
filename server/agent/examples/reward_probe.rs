//! Temporary probe (deleted after use): can an open-loop gait beat standing under R_v?
#![allow(missing_docs, clippy::print_stdout, clippy::unwrap_used)]
use hrl_agent::{LibrarySpec, behaviour_reward};
use hrl_sim::AntEnv;
use rand::{Rng, SeedableRng};

fn main() {
    let gear: u32 = std::env::args().nth(1).map_or(150, |s| s.parse().unwrap());
    let speed: f64 = std::env::args().nth(2).map_or(0.05, |s| s.parse().unwrap());
    let spec = LibrarySpec {
        gear,
        ..LibrarySpec::default()
    };
    let v = [speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    let mut env = AntEnv::new(spec.env_config(3, false).unwrap()).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut best = (f64::MIN, f64::MIN, vec![]);
    let steps = 300;
    for trial in 0..3000 {
        let p: Vec<f64> = (0..18).map(|_| rng.random_range(0.0..1.0)).collect();
        let f = 0.5 + 3.5 * p[0];
        let mut obs = env.reset();
        let mut sum = 0.0;
        let mut n = 0;
        let mut x0 = 0.0;
        let mut fell = false;
        for t in 0..steps {
            let ph = std::f64::consts::TAU * f * t as f64 * 0.05;
            let a: Vec<f64> = (0..8)
                .map(|k| {
                    p[1 + k] * (ph + std::f64::consts::TAU * p[9 + k]).sin() + (p[17] - 0.5) * 0.0
                })
                .collect();
            let out = env.step(&a).unwrap();
            if t >= 50 {
                sum += behaviour_reward(&obs.mid, &out.observation.mid, &v);
                n += 1;
            }
            if t == 49 {
                x0 = out.observation.mid[0];
            }
            obs = out.observation;
            if out.fell {
                fell = true;
                break;
            }
        }
        if fell || n == 0 {
            continue;
        }
        let r = sum / n as f64;
        let dx = (obs.mid[0] - x0) / n as f64;
        if dx > best.1 {
            best = (r, dx, p.clone());
            println!(
                "trial {trial}: reward/step {r:.4} dx/step {dx:.4} f {f:.2} wobble {:.4}",
                1.0 - r - (speed - dx).abs()
            );
        }
    }
    println!(
        "standing (zero action) for reference: 1 - speed - eps; best {:.4} dx {:.4}",
        best.0, best.1
    );
}
