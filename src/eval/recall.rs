//! Recall at (metres, degrees) thresholds and median errors, overall and per name group.
//!
//! A query in the ground truth but missing from the results (not localized, failed) counts as a
//! failure with infinite error.

use crate::pose::Pose;
use std::collections::{BTreeMap, HashMap};

/// A success threshold: centre error ≤ `meters` and rotation error ≤ `degrees`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Threshold {
    pub meters: f64,
    pub degrees: f64,
}

/// The paper's thresholds: (25 cm, 2°), (50 cm, 5°), (1 m, 10°).
pub const DEFAULT_THRESHOLDS: [Threshold; 3] = [
    Threshold { meters: 0.25, degrees: 2.0 },
    Threshold { meters: 0.5, degrees: 5.0 },
    Threshold { meters: 1.0, degrees: 10.0 },
];

/// Scores of one group of queries.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalGroup {
    pub name: String,
    pub count: usize,
    pub missing: usize,
    /// Recall per threshold, in [0, 1].
    pub recall: Vec<f64>,
    /// Median centre error (m) and rotation error (deg); infinite when half or more are missing.
    pub median_m: f64,
    pub median_deg: f64,
}

/// Tokens of a query name that name a group: `phone_day_0003.jpg` → `phone`, `day`, `phone_day`.
fn groups_of(name: &str) -> Vec<String> {
    let base = name.rsplit('/').next().unwrap_or(name);
    let stem = base.split('.').next().unwrap_or(base);
    let toks: Vec<&str> = stem.split('_').filter(|t| !t.is_empty() && !t.chars().any(|c| c.is_ascii_digit())).collect();
    let mut g: Vec<String> = toks.iter().map(|t| t.to_string()).collect();
    if toks.len() >= 2 {
        g.push(format!("{}_{}", toks[0], toks[1]));
    }
    g.sort();
    g.dedup();
    g
}

fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) }
}

/// Evaluates `results` against `gt` (both `name → pose`). Groups: `all`, then every name group
/// (see the module docs) with at least one query.
pub fn evaluate(results: &[(String, Pose)], gt: &[(String, Pose)], thresholds: &[Threshold]) -> Vec<EvalGroup> {
    let res: HashMap<&str, &Pose> = results.iter().map(|(n, p)| (n.as_str(), p)).collect();
    let mut errors: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for (name, g) in gt {
        let e = match res.get(name.as_str()) {
            Some(p) => (p.center_dist_to(g), p.angle_deg_to(g)),
            None => (f64::INFINITY, f64::INFINITY),
        };
        errors.entry("all".into()).or_default().push(e);
        for grp in groups_of(name) {
            errors.entry(grp).or_default().push(e);
        }
    }
    let mut out = Vec::new();
    let mut push = |name: &str, errs: &Vec<(f64, f64)>| {
        let n = errs.len();
        let recall = thresholds
            .iter()
            .map(|t| errs.iter().filter(|(m, d)| *m <= t.meters && *d <= t.degrees).count() as f64 / n.max(1) as f64)
            .collect();
        let mut m: Vec<f64> = errs.iter().map(|e| e.0).collect();
        let mut d: Vec<f64> = errs.iter().map(|e| e.1).collect();
        out.push(EvalGroup {
            name: name.to_string(),
            count: n,
            missing: errs.iter().filter(|e| e.0.is_infinite()).count(),
            recall,
            median_m: median(&mut m),
            median_deg: median(&mut d),
        });
    };
    if let Some(all) = errors.get("all") {
        push("all", all);
    }
    for (k, v) in &errors {
        if k != "all" {
            push(k, v);
        }
    }
    out
}

/// A plain-text recall table.
pub fn format_table(groups: &[EvalGroup], thresholds: &[Threshold]) -> String {
    let mut s = format!("{:<14} {:>5} {:>7}", "group", "n", "failed");
    for t in thresholds {
        s.push_str(&format!(" {:>13}", format!("{}m,{}°", t.meters, t.degrees)));
    }
    s.push_str(&format!(" {:>10} {:>10}\n", "med_m", "med_deg"));
    for g in groups {
        s.push_str(&format!("{:<14} {:>5} {:>7}", g.name, g.count, g.missing));
        for r in &g.recall {
            s.push_str(&format!(" {:>12.1}%", 100.0 * r));
        }
        s.push_str(&format!(" {:>10.4} {:>10.3}\n", g.median_m, g.median_deg));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{UnitQuaternion, Vector3};

    #[test]
    fn recall_counts_missing_as_failures_and_splits_groups() {
        let q = UnitQuaternion::identity();
        let gt: Vec<(String, Pose)> = ["phone_day_0", "phone_night_1", "uav_day_2", "uav_day_3"]
            .iter()
            .map(|n| (n.to_string(), Pose::from_center(&q, &Vector3::zeros())))
            .collect();
        let off = |m: f64, deg: f64| Pose::from_center(&UnitQuaternion::from_euler_angles(0.0, 0.0, deg.to_radians()), &Vector3::new(m, 0.0, 0.0));
        let res = vec![
            ("phone_day_0".to_string(), off(0.1, 1.0)),
            ("phone_night_1".to_string(), off(0.7, 1.0)),
            ("uav_day_2".to_string(), off(0.3, 6.0)),
        ];
        let g = evaluate(&res, &gt, &DEFAULT_THRESHOLDS);
        let all = &g[0];
        assert_eq!((all.name.as_str(), all.count, all.missing), ("all", 4, 1));
        assert_eq!(all.recall, vec![0.25, 0.25, 0.75]);
        let phone = g.iter().find(|x| x.name == "phone").unwrap();
        assert_eq!(phone.recall, vec![0.5, 0.5, 1.0]);
        let day = g.iter().find(|x| x.name == "day").unwrap();
        assert_eq!(day.count, 3);
        assert!(g.iter().any(|x| x.name == "uav_day" && x.missing == 1));
        assert!(format_table(&g, &DEFAULT_THRESHOLDS).contains("uav_day"));
    }
}
