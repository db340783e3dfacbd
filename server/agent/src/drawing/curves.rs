//! Learning curves as CSV tables and a hand-written SVG line chart (no plotting dependency).

use std::fmt::Write;

use crate::low::records::LearningCurve;

/// `behaviour,name,env_step,return,length,terminated`, one row per episode.
pub fn episodes_csv(curves: &[(&str, &LearningCurve)]) -> String {
    let mut s = String::from("behaviour,name,env_step,return,length,terminated\n");
    for (b, (name, c)) in curves.iter().enumerate() {
        for e in &c.episodes {
            let _ = writeln!(
                s,
                "{b},{},{},{},{},{}",
                csv_field(name),
                e.env_step,
                e.ret,
                e.length,
                e.terminated
            );
        }
    }
    s
}

/// `behaviour,name,env_step,updates,critic_loss,actor_loss,q_mean`, one row per curve point
/// (`actor_loss` empty where the window had no policy update).
pub fn losses_csv(curves: &[(&str, &LearningCurve)]) -> String {
    let mut s = String::from("behaviour,name,env_step,updates,critic_loss,actor_loss,q_mean\n");
    for (b, (name, c)) in curves.iter().enumerate() {
        for l in &c.losses {
            let actor = l.actor_loss.map(|a| a.to_string()).unwrap_or_default();
            let _ = writeln!(
                s,
                "{b},{},{},{},{},{actor},{}",
                csv_field(name),
                l.env_step,
                l.updates,
                l.critic_loss,
                l.q_mean
            );
        }
    }
    s
}

/// `behaviour,name,env_step,library_env_steps,train_secs,progress,drift,falls,rollouts,meets_bar`,
/// one row per evaluation during training.
pub fn evaluations_csv(curves: &[(&str, &LearningCurve)]) -> String {
    let mut s = String::from(
        "behaviour,name,env_step,library_env_steps,train_secs,progress,drift,falls,rollouts,\
         meets_bar\n",
    );
    for (b, (name, c)) in curves.iter().enumerate() {
        for e in &c.evaluations {
            let _ = writeln!(
                s,
                "{b},{},{},{},{:.1},{},{},{},{},{}",
                csv_field(name),
                e.env_step,
                e.library_env_steps,
                e.train_secs,
                e.progress,
                e.drift,
                e.falls,
                e.rollouts,
                e.meets_bar
            );
        }
    }
    s
}

/// Quotes a CSV field when it holds a comma, quote or newline.
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

pub(crate) fn xml_escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// Round tick step (1, 2 or 5 times a power of ten) giving about `n` ticks over `span`.
pub(crate) fn tick_step(span: f64, n: f64) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / n;
    let mag = 10_f64.powf(raw.log10().floor());
    let r = raw / mag;
    mag * if r < 1.5 {
        1.0
    } else if r < 3.5 {
        2.0
    } else if r < 7.5 {
        5.0
    } else {
        10.0
    }
}

pub(crate) fn fmt_tick(v: f64) -> String {
    let a = v.abs();
    if a >= 1e6 {
        format!("{:.1}M", v / 1e6)
    } else if a >= 1e3 {
        format!("{}K", v / 1e3)
    } else if a == 0.0 || a >= 1.0 {
        format!("{v}")
    } else {
        format!("{v:.2}")
    }
}

pub(crate) const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

/// An SVG chart of episode return against environment steps, one polyline per behaviour,
/// each a moving average over `window` episodes (the raw returns of a TD3 run are noisy).
pub fn returns_svg(title: &str, curves: &[(&str, &LearningCurve)], window: usize) -> String {
    let window = window.max(1);
    let series: Vec<Vec<(f64, f64)>> = curves
        .iter()
        .map(|(_, c)| {
            let mut sum = 0.0;
            c.episodes
                .iter()
                .enumerate()
                .map(|(i, e)| {
                    sum += e.ret;
                    if i >= window {
                        sum -= c.episodes[i - window].ret;
                    }
                    (e.env_step as f64, sum / (i + 1).min(window) as f64)
                })
                .collect()
        })
        .collect();
    let named: Vec<(String, Vec<(f64, f64)>)> = curves
        .iter()
        .map(|(name, _)| (*name).to_string())
        .zip(series)
        .collect();
    crate::drawing::svg::line_chart_svg(
        title,
        "environment steps",
        &format!("episode return (mean of {window})"),
        &named,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::low::records::{EpisodeRecord, LossRecord};

    fn curve() -> LearningCurve {
        LearningCurve {
            episodes: (1..=5)
                .map(|i| EpisodeRecord {
                    env_step: 100 * i,
                    ret: i as f64,
                    length: 100,
                    terminated: i == 2,
                })
                .collect(),
            losses: vec![LossRecord {
                env_step: 500,
                updates: 50,
                critic_loss: 0.5,
                actor_loss: None,
                q_mean: 1.0,
            }],
            evaluations: Vec::new(),
        }
    }

    #[test]
    fn csv_has_one_row_per_record() {
        let c = curve();
        let e = episodes_csv(&[("+x", &c), ("a,b", &c)]);
        assert_eq!(e.lines().count(), 11);
        assert!(
            e.lines()
                .nth(2)
                .expect("row")
                .starts_with("0,+x,200,2,100,true")
        );
        assert!(e.contains("1,\"a,b\",100,1,100,false"));
        let l = losses_csv(&[("+x", &c)]);
        assert_eq!(l.lines().nth(1), Some("0,+x,500,50,0.5,,1"));
    }

    #[test]
    fn svg_is_well_formed_with_one_polyline_per_behaviour() {
        let c = curve();
        let svg = returns_svg(
            "test <lib>",
            &[("+x", &c), ("-x", &LearningCurve::default()), ("+y", &c)],
            2,
        );
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert!(svg.contains("test &lt;lib&gt;"));
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        // Moving average of 2 over returns 1..5 ends at 4.5.
        assert!((tick_step(95.0, 6.0) - 20.0).abs() < 1e-12);
    }
}
