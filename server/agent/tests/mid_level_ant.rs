//! The acceptance check on the real MuJoCo Ant: behaviour dynamics learnt from a short
//! recorded run drive the ant measurably closer to a nearby goal than a random policy does.
//!
//! No trained behaviour library is available to a fast test (TD3 needs ~400K steps per
//! behaviour), so the behaviours here are hand-made open-loop gaits: each drives the eight
//! motors with sinusoids, found once by a random search (300 random draws then 500 local
//! perturbations, 200 steps from rest each) over frequency, amplitudes, phases and offsets,
//! scored by progress along +x, -x, +y or -y minus sideways drift, falls and heading change.
//! From rest they walk 7-15 m in 200 steps, but their heading drifts, their direction depends
//! on the phase they start in, and they ignore s^l, so switching between them mid-stride is
//! rough: a noisy library, which is why the check averages over eight goals.
//!
//! The check: record 300 steps of each gait from rest (the "short run"), train the four
//! dynamics models on it (paper network, world frame), then from rest at the origin navigate
//! to 8 goals 3 m away in every direction with a 200-step budget, against a policy that runs a
//! uniformly random behaviour each step for the same 200 steps.

use std::cell::Cell;

use anyhow::{Result, ensure};
use hrl_agent::{
    BehaviourPolicies, DynamicsConfig, DynamicsSet, Environment, NavigationConfig, go_to,
    record_behaviour,
};
use hrl_sim::{AntEnv, EnvConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// One gait: `a_j(t) = clamp(o_j + A_j sin(w t + phi_j), -1, 1)` per joint, in qpos joint order
/// (hip_1, ankle_1, ..., hip_4, ankle_4).
struct Gait {
    w: f64,
    a: [f64; 8],
    ph: [f64; 8],
    o: [f64; 8],
}

/// The joint (qpos order) each action drives, in Gymnasium's action order (hip_4, ankle_4,
/// hip_1, ankle_1, ...).
const JOINT_OF_ACTION: [usize; 8] = [6, 7, 0, 1, 2, 3, 4, 5];

#[rustfmt::skip]
const GAITS: [Gait; 4] = [
    // +x
    Gait { w: 1.1709526267151038,
        a: [0.20881671344566125, 0.8101065014881658, 0.18991835319362868, 0.7535069199159833, 0.22755925273668143, 0.4402317105567251, 0.3949452031387637, 0.8067385035083448],
        ph: [-0.10175620400596595, 1.0075939360211779, 3.286592199555437, 2.755315118010876, 1.88129013953313, 4.234341811265447, 3.2675959298151316, 6.05196091345597],
        o: [0.027530465338771598, 0.035691943794961635, 0.5379411567364044, -0.3225985633159876, 0.26446216331805117, -0.32382084049880344, 0.05039795065056495, -0.09332210820380644] },
    // -x
    Gait { w: 0.8747545694506308,
        a: [0.8235190988431306, 0.0, 0.23136190297299722, 0.25973171387342664, 0.48107958573039317, 0.4834632389068326, 0.86082423541662, 0.019399630079600716],
        ph: [2.260393294229747, 4.5493622443374795, 5.690119812286894, 1.5357533698300527, 5.133100939848277, 5.987174735265457, 2.8183157717878013, 2.738840677566779],
        o: [0.2985404067347924, -0.4425167110726631, 0.36636788940502396, 0.25687154000044216, -0.22297064973182323, -0.0811201938978526, -0.15438152404760652, -0.407475580437094] },
    // +y
    Gait { w: 0.9366960977632842,
        a: [0.36218477189724124, 1.0, 0.31296071514460994, 0.6821150278249887, 0.9334982591542798, 0.8907749920750796, 0.7085721221147704, 0.0809971130465685],
        ph: [1.2076499208553928, 4.867632781611724, 6.78177658828733, 5.200048418897732, 4.238446784575998, 3.692782503424664, 6.058631747630096, 1.7312196120975358],
        o: [-0.13571048764401583, -0.15395625754543413, 0.20113806392982933, 0.01903161793697515, 0.24724490046425515, 0.09364221954622948, -0.010549962804088306, -0.19625372745182057] },
    // -y
    Gait { w: 0.46824951517896873,
        a: [0.07336503603173497, 0.07588268489530019, 0.8920991831168901, 0.43839719076017725, 0.640658133641297, 0.4358228008527629, 1.0, 0.7705216705933617],
        ph: [-0.027651758505857327, 3.3640625298814726, 4.427225926702815, 5.805308232311252, 0.21388877061679534, -0.05977431603786737, 6.152459019217883, 5.963791679971436],
        o: [0.1163134331397894, -0.46902125706985465, 0.39217086286848957, -0.10676551076231418, -0.2582283139251083, 0.4351885727340267, -0.1775928626805353, 0.19167524731229368] },
];

/// The four gaits as a behaviour library. Each gait has its own clock, which advances only
/// while it runs, so a gait picked again resumes its stride.
struct Gaits {
    t: [Cell<u64>; 4],
}

impl Gaits {
    fn new() -> Self {
        Self {
            t: Default::default(),
        }
    }

    fn restart(&self) {
        self.t.iter().for_each(|t| t.set(0));
    }
}

impl BehaviourPolicies for Gaits {
    fn len(&self) -> usize {
        GAITS.len()
    }

    fn act(&self, behaviour: usize, _low: &[f64]) -> hrl_agent::Result<Vec<f64>> {
        let clock = &self.t[behaviour];
        let t = clock.get();
        clock.set(t + 1);
        let g = &GAITS[behaviour];
        let mut action = vec![0.0; 8];
        for (k, &j) in JOINT_OF_ACTION.iter().enumerate() {
            action[k] = (g.o[j] + g.a[j] * (g.w * t as f64 + g.ph[j]).sin()).clamp(-1.0, 1.0);
        }
        Ok(action)
    }
}

/// Picks a behaviour uniformly at random every step (the random policy over the library).
struct RandomChoice<'a> {
    inner: &'a Gaits,
    rng: std::cell::RefCell<ChaCha8Rng>,
}

impl BehaviourPolicies for RandomChoice<'_> {
    fn len(&self) -> usize {
        self.inner.len()
    }

    fn act(&self, _behaviour: usize, low: &[f64]) -> hrl_agent::Result<Vec<f64>> {
        let b = self.rng.borrow_mut().random_range(0..self.inner.len());
        self.inner.act(b, low)
    }
}

fn distance(env: &AntEnv, goal: [f64; 2]) -> f64 {
    let p = env.observation().high;
    (p[0] - goal[0]).hypot(p[1] - goal[1])
}

#[test]
fn dynamics_learnt_on_a_short_run_drive_the_ant_closer_than_random() -> Result<()> {
    let mut env = AntEnv::new(EnvConfig::default())?;
    let gaits = Gaits::new();
    // The short run: 300 steps of each behaviour from rest.
    let trajs = (0..4)
        .map(|b| {
            gaits.restart();
            record_behaviour(&mut env, &gaits, b, 300, 300)
        })
        .collect::<hrl_agent::Result<Vec<_>>>()?;
    let cfg = DynamicsConfig {
        batch_size: 64,
        epochs: 60,
        ..DynamicsConfig::default()
    };
    let names: Vec<String> = ["+x", "-x", "+y", "-y"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    let dynamics = DynamicsSet::train(&names, &trajs, &cfg)?;
    for m in dynamics.models() {
        let r = m.report();
        eprintln!(
            "{}: {} pairs, mean change {:?}, held-out xy error {:.3} m (p95 {:.3}, constant baseline {:.3})",
            m.name(),
            r.train_pairs,
            r.mean_xy_change,
            r.heldout_xy_error_mean.unwrap_or(f64::NAN),
            r.heldout_xy_error_p95.unwrap_or(f64::NAN),
            r.heldout_xy_baseline_mean.unwrap_or(f64::NAN),
        );
    }

    let budget = 200;
    let mut mpc_final = Vec::new();
    let mut random_final = Vec::new();
    let goals: Vec<[f64; 2]> = (0..8)
        .map(|k| {
            let a = std::f64::consts::FRAC_PI_4 * k as f64 + 0.3;
            [3.0 * a.cos(), 3.0 * a.sin()]
        })
        .collect();
    for (i, goal) in goals.into_iter().enumerate() {
        env.reset_at_rest()?;
        gaits.restart();
        let start = distance(&env, goal);
        let mut nav_cfg = NavigationConfig::default();
        nav_cfg.mpc.seed = i as u64;
        let r = go_to(&mut env, &gaits, &dynamics, &goal, budget, &nav_cfg)?;
        env.reset_at_rest()?;
        gaits.restart();
        let random = RandomChoice {
            inner: &gaits,
            rng: std::cell::RefCell::new(ChaCha8Rng::seed_from_u64(i as u64)),
        };
        let mut cfg_rand = nav_cfg.clone();
        cfg_rand.stop_at_goal = false;
        let rr = go_to(&mut env, &random, &dynamics, &goal, budget, &cfg_rand)?;
        eprintln!(
            "goal {goal:?} from {start:.2} m: MPC {:.2} m after {} steps ({} falls, counts {:?}); random {:.2} m",
            r.final_distance, r.steps, r.falls, r.behaviour_counts, rr.final_distance
        );
        mpc_final.push(r.final_distance);
        random_final.push(rr.final_distance);
    }
    let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
    let (m, r) = (mean(&mpc_final), mean(&random_final));
    let reached = mpc_final.iter().filter(|d| **d < 0.5).count();
    eprintln!(
        "mean final distance: MPC {m:.2} m ({reached} of 8 reached), random {r:.2} m, start 3 m"
    );
    // Seen here: MPC 1.26 m (3 reached), random 3.56 m. With the heading frame: 0.97 m.
    ensure!(
        m < 0.6 * r,
        "MPC {m} m is not clearly better than random {r} m"
    );
    ensure!(m < 0.6 * 3.0, "MPC {m} m did not clearly close the 3 m");
    Ok(())
}
