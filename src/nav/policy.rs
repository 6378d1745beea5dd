//! The built-in navigation policies of `navigate`: `follow-goal` (an oracle
//! that follows the true goal angle, optionally with Gaussian noise: a
//! localizer of known error) and `random`. Pure functions of what they are
//! shown; their randomness comes from a seeded generator per unit, so the
//! same unit gets the same actions whatever the thread count.

use crate::geometry::{wrap_deg, Action};

/// A built-in policy, as `--policy` names it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Policy {
    /// Follows the true goal angle (plus noise of `noise_deg` standard
    /// deviation, drawn with `seed`).
    FollowGoal {
        /// Standard deviation of the angle noise, degrees.
        noise_deg: f64,
        /// Seed of the noise and of the coin after a failed move.
        seed: u64,
    },
    /// Uniformly random navigation actions.
    Random {
        /// Seed.
        seed: u64,
    },
}

/// Why a `--policy` is refused.
#[derive(Debug, thiserror::Error)]
#[error("unknown policy '{0}': use follow-goal, follow-goal:noise=DEG[,seed=S] or random[:seed=S]")]
pub struct UnknownPolicy(pub String);

impl Policy {
    /// Parses `follow-goal`, `follow-goal:noise=DEG[,seed=S]`, `random[:seed=S]`.
    pub fn parse(s: &str) -> Result<Policy, UnknownPolicy> {
        let bad = || UnknownPolicy(s.to_string());
        let (name, params) = s.split_once(':').unwrap_or((s, ""));
        let mut noise = 0.0;
        let mut seed = 0u64;
        for kv in params.split(',').filter(|p| !p.is_empty()) {
            let (k, v) = kv.split_once('=').ok_or_else(bad)?;
            match k.trim() {
                "noise" if name == "follow-goal" => {
                    noise = v.trim().parse::<f64>().map_err(|_| bad())?;
                    if !(noise.is_finite() && (0.0..=360.0).contains(&noise)) {
                        return Err(bad());
                    }
                }
                "seed" => seed = v.trim().parse().map_err(|_| bad())?,
                _ => return Err(bad()),
            }
        }
        match name {
            "follow-goal" => Ok(Policy::FollowGoal {
                noise_deg: noise,
                seed,
            }),
            "random" => Ok(Policy::Random { seed }),
            _ => Err(bad()),
        }
    }

    /// The seed of one unit's generator.
    fn seed(&self) -> u64 {
        match *self {
            Policy::FollowGoal { seed, .. } | Policy::Random { seed } => seed,
        }
    }

    /// The generator of one unit, from the policy's seed and the unit's key.
    pub fn rng(&self, unit_key: &str) -> Rng {
        let mut h = 0xcbf2_9ce4_8422_2325u64 ^ self.seed().wrapping_mul(0x9e37_79b9_7f4a_7c15);
        for b in unit_key.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
        Rng(h)
    }
}

impl std::fmt::Display for Policy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match *self {
            Policy::FollowGoal { noise_deg, seed } if noise_deg == 0.0 && seed == 0 => {
                f.write_str("follow-goal")
            }
            Policy::FollowGoal { noise_deg, seed } => {
                write!(f, "follow-goal:noise={noise_deg},seed={seed}")
            }
            Policy::Random { seed } => write!(f, "random:seed={seed}"),
        }
    }
}

/// splitmix64: small, fast, and the same on every machine.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box-Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// A fair coin.
    pub fn coin(&mut self) -> bool {
        self.next_u64() >> 63 == 1
    }
}

/// What a built-in policy sees at a step: the truth about the goal (it is
/// an oracle) and how its last action went.
#[derive(Debug, Clone, Copy)]
pub struct Truth {
    /// The true goal angle from the heading, degrees in (-180, 180].
    pub rel_deg: f64,
    /// Whether the agent stands on the goal's cell.
    pub on_goal_cell: bool,
    /// The goal's rotation minus the agent's, wrapped into (-180, 180].
    pub heading_off_deg: f64,
    /// The goal's horizon minus the agent's, degrees.
    pub horizon_off_deg: i32,
    /// The last action and whether it succeeded (`None` at t = 0).
    pub last: Option<(Action, bool)>,
}

/// A policy's choice: an action (`None` is `<<stop>>`) and its estimate of
/// the goal angle as `[sin, cos]`, if it makes one.
pub type Choice = (Option<Action>, Option<[f64; 2]>);

/// The five navigation actions `random` draws from.
const NAV: [Action; 5] = [
    Action::MoveAhead,
    Action::RotateLeft,
    Action::RotateRight,
    Action::LookUp,
    Action::LookDown,
];

impl Policy {
    /// The choice at one step.
    pub fn choose(&self, truth: &Truth, rng: &mut Rng) -> Choice {
        match *self {
            Policy::Random { .. } => (Some(NAV[(rng.next_u64() % 5) as usize]), None),
            Policy::FollowGoal { noise_deg, .. } => {
                let angle = wrap_deg(truth.rel_deg + noise_deg * rng.normal());
                let (s, c) = angle.to_radians().sin_cos();
                let turn = |deg: f64| {
                    if deg > 0.0 {
                        Action::RotateRight
                    } else {
                        Action::RotateLeft
                    }
                };
                let action = if truth.on_goal_cell {
                    if truth.heading_off_deg.abs() > 1e-9 {
                        Some(turn(truth.heading_off_deg))
                    } else if truth.horizon_off_deg > 0 {
                        Some(Action::LookDown)
                    } else if truth.horizon_off_deg < 0 {
                        Some(Action::LookUp)
                    } else {
                        None
                    }
                } else if truth.last == Some((Action::MoveAhead, false)) {
                    // Blocked: a side a seeded coin picks.
                    Some(if rng.coin() {
                        Action::RotateRight
                    } else {
                        Action::RotateLeft
                    })
                } else if angle.abs() > 45.0 {
                    Some(turn(angle))
                } else {
                    Some(Action::MoveAhead)
                };
                (action, Some([s, c]))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth(rel: f64) -> Truth {
        Truth {
            rel_deg: rel,
            on_goal_cell: false,
            heading_off_deg: 0.0,
            horizon_off_deg: 0,
            last: None,
        }
    }

    #[test]
    fn parses_the_policy_names() {
        assert_eq!(
            Policy::parse("follow-goal").unwrap(),
            Policy::FollowGoal {
                noise_deg: 0.0,
                seed: 0
            }
        );
        assert_eq!(
            Policy::parse("follow-goal:noise=30,seed=7").unwrap(),
            Policy::FollowGoal {
                noise_deg: 30.0,
                seed: 7
            }
        );
        assert_eq!(
            Policy::parse("random:seed=3").unwrap(),
            Policy::Random { seed: 3 }
        );
        for bad in [
            "fly",
            "random:noise=3",
            "follow-goal:noise=x",
            "follow-goal:noise=-1",
        ] {
            assert!(Policy::parse(bad).is_err(), "{bad}");
        }
        for s in [
            "follow-goal",
            "follow-goal:noise=15,seed=2",
            "random:seed=0",
        ] {
            assert_eq!(Policy::parse(s).unwrap().to_string(), s);
        }
    }

    #[test]
    fn the_follower_turns_towards_the_goal_and_walks() {
        let p = Policy::parse("follow-goal").unwrap();
        let mut rng = p.rng("u");
        assert_eq!(
            p.choose(&truth(90.0), &mut rng).0,
            Some(Action::RotateRight)
        );
        assert_eq!(
            p.choose(&truth(-60.0), &mut rng).0,
            Some(Action::RotateLeft)
        );
        assert_eq!(p.choose(&truth(30.0), &mut rng).0, Some(Action::MoveAhead));
        // Its estimate is the true angle without noise.
        let [s, c] = p.choose(&truth(30.0), &mut rng).1.unwrap();
        assert!((s.atan2(c).to_degrees() - 30.0).abs() < 1e-9);
        // On the goal cell: the goal heading, then the horizon, then stop.
        let on = |h: f64, v: i32| Truth {
            on_goal_cell: true,
            heading_off_deg: h,
            horizon_off_deg: v,
            ..truth(0.0)
        };
        assert_eq!(
            p.choose(&on(-90.0, 15), &mut rng).0,
            Some(Action::RotateLeft)
        );
        assert_eq!(p.choose(&on(0.0, 15), &mut rng).0, Some(Action::LookDown));
        assert_eq!(p.choose(&on(0.0, -15), &mut rng).0, Some(Action::LookUp));
        assert_eq!(p.choose(&on(0.0, 0), &mut rng).0, None);
        // Blocked: it turns, to either side over many units.
        let blocked = Truth {
            last: Some((Action::MoveAhead, false)),
            ..truth(0.0)
        };
        let sides: std::collections::HashSet<_> = (0..32)
            .map(|i| p.choose(&blocked, &mut p.rng(&i.to_string())).0)
            .collect();
        assert_eq!(sides.len(), 2, "{sides:?}");
    }

    #[test]
    fn noise_has_the_asked_spread_and_the_same_seed_gives_the_same_draws() {
        let p = Policy::parse("follow-goal:noise=30").unwrap();
        let mut rng = p.rng("unit");
        let errs: Vec<f64> = (0..4000)
            .map(|_| {
                let [s, c] = p.choose(&truth(0.0), &mut rng).1.unwrap();
                s.atan2(c).to_degrees()
            })
            .collect();
        let sd = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
        assert!((sd - 30.0).abs() < 2.0, "{sd}");
        let a: Vec<u64> = (0..5).map(|_| p.rng("k").next_u64()).collect();
        assert!(a.windows(2).all(|w| w[0] == w[1]));
        assert_ne!(p.rng("k").next_u64(), p.rng("l").next_u64());
    }
}
