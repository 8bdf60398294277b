//! Closed-loop metrics on a sampled trace: integral and RMS error, the overshoot and settling
//! time of each reference step, and timing statistics.

use std::time::Duration;

use serde::Serialize;

/// Integral of the absolute error `sum |r_k - y_k| dt` over a uniformly sampled trace
/// [units of y times s].
pub fn iae(reference: &[f64], output: &[f64], dt: f64) -> f64 {
    reference
        .iter()
        .zip(output)
        .map(|(r, y)| (r - y).abs())
        .sum::<f64>()
        * dt
}

/// Root-mean-square error over the trace [units of y].
pub fn rms_error(reference: &[f64], output: &[f64]) -> f64 {
    let n = reference.len().min(output.len());
    if n == 0 {
        return 0.0;
    }
    (reference
        .iter()
        .zip(output)
        .map(|(r, y)| (r - y).powi(2))
        .sum::<f64>()
        / n as f64)
        .sqrt()
}

/// The response to one step of the reference.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepResponse {
    /// sample at which the reference stepped [-]
    pub index: usize,
    /// the step r_new - r_old [units of y]
    pub size: f64,
    /// largest excursion beyond the new level in the step's direction, relative to |size|,
    /// until the reference changes again [-] (0: none)
    pub overshoot: f64,
    /// time from the step after which |y - r| <= band |r| holds until the reference changes
    /// again \[s\]; None when it never settles within the segment
    pub settling_time: Option<f64>,
}

/// The steps of `reference`: changes between consecutive samples larger than `min_step`
/// (a ramp's small increments are not steps), each with its overshoot and its settling time
/// within the relative `band` [-] (e.g. 0.05).
pub fn step_responses(
    reference: &[f64],
    output: &[f64],
    dt: f64,
    min_step: f64,
    band: f64,
) -> Vec<StepResponse> {
    let n = reference.len().min(output.len());
    let starts: Vec<usize> = (1..n)
        .filter(|&k| (reference[k] - reference[k - 1]).abs() > min_step)
        .collect();
    let mut out = Vec::new();
    for (s, &k) in starts.iter().enumerate() {
        let size = reference[k] - reference[k - 1];
        // the segment lasts while the reference stays at the new level
        let mut end = k + 1;
        while end < n && reference[end] == reference[k] {
            end += 1;
        }
        if let Some(&next) = starts.get(s + 1) {
            end = end.min(next);
        }
        let level = reference[k];
        let overshoot = output[k..end]
            .iter()
            .map(|y| (y - level) * size.signum() / size.abs())
            .fold(0.0, f64::max);
        let outside = (k..end)
            .rev()
            .find(|&i| (output[i] - reference[i]).abs() > band * reference[i].abs());
        let settling_time = match outside {
            None => Some(0.0),
            Some(i) if i + 1 < end => Some((i + 1 - k) as f64 * dt),
            Some(_) => None,
        };
        out.push(StepResponse {
            index: k,
            size,
            overshoot,
            settling_time,
        });
    }
    out
}

/// The largest relative overshoot over the steps of `reference` (see [`step_responses`]) [-].
pub fn overshoot(reference: &[f64], output: &[f64], min_step: f64) -> f64 {
    step_responses(reference, output, 1.0, min_step, f64::INFINITY)
        .iter()
        .map(|s| s.overshoot)
        .fold(0.0, f64::max)
}

/// The longest settling time within the relative `band` over the steps of `reference` \[s\];
/// None when some step never settles (see [`step_responses`]).
pub fn settling_time(
    reference: &[f64],
    output: &[f64],
    dt: f64,
    min_step: f64,
    band: f64,
) -> Option<f64> {
    step_responses(reference, output, dt, min_step, band)
        .iter()
        .try_fold(0.0, |m: f64, s| s.settling_time.map(|t| m.max(t)))
}

/// The longest settling time within the relative `band` over the steps of `reference` \[s\], as
/// [`settling_time`] but with the last `lead` samples before each following step left out of
/// its segment: a controller with preview (the MPC) moves the output ahead of a step it sees
/// coming, which is not a failure to settle on the level before it. None when some step never
/// settles within what is left of its segment.
pub fn settling_time_with_preview(
    reference: &[f64],
    output: &[f64],
    dt: f64,
    min_step: f64,
    band: f64,
    lead: usize,
) -> Option<f64> {
    let n = reference.len().min(output.len());
    let starts: Vec<usize> = (1..n)
        .filter(|&k| (reference[k] - reference[k - 1]).abs() > min_step)
        .collect();
    let mut worst: f64 = 0.0;
    for (s, &k) in starts.iter().enumerate() {
        let end = match starts.get(s + 1) {
            Some(&next) => next.saturating_sub(lead).max(k + 1),
            None => n,
        };
        let outside = (k..end)
            .rev()
            .find(|&i| (output[i] - reference[i]).abs() > band * reference[i].abs());
        let settle = match outside {
            None => 0.0,
            Some(i) if i + 1 < end => (i + 1 - k) as f64 * dt,
            Some(_) => return None,
        };
        worst = worst.max(settle);
    }
    Some(worst)
}

/// Median, 99th percentile (nearest rank), maximum and mean of a set of durations \[s\].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TimingStats {
    /// how many [-]
    pub count: usize,
    /// median \[s\]
    pub median: f64,
    /// 99th percentile, nearest rank \[s\]
    pub p99: f64,
    /// maximum \[s\]
    pub max: f64,
    /// mean \[s\]
    pub mean: f64,
}

impl TimingStats {
    /// The statistics of `times` (all zero when empty).
    pub fn of(times: &[Duration]) -> Self {
        if times.is_empty() {
            return Self::default();
        }
        let mut s: Vec<f64> = times.iter().map(Duration::as_secs_f64).collect();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let rank = |p: f64| s[((p * n as f64).ceil() as usize).clamp(1, n) - 1];
        let median = if n % 2 == 1 {
            s[n / 2]
        } else {
            0.5 * (s[n / 2 - 1] + s[n / 2])
        };
        Self {
            count: n,
            median,
            p99: rank(0.99),
            max: s[n - 1],
            mean: s.iter().sum::<f64>() / n as f64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_a_constant_offset() {
        let r = vec![1.0; 100];
        let y = vec![0.9; 100];
        assert!((iae(&r, &y, 0.01) - 0.1).abs() < 1e-12);
        assert!((rms_error(&r, &y) - 0.1).abs() < 1e-12);
        assert_eq!(iae(&r, &r, 0.01), 0.0);
    }

    #[test]
    fn overshoot_and_settling_of_a_known_response() {
        // step from 1 to 2 at sample 2; the output overshoots to 2.3, then settles at sample 5
        let r = [1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0];
        let y = [1.0, 1.0, 1.5, 2.3, 2.2, 2.04, 2.0, 1.99];
        let s = step_responses(&r, &y, 0.1, 0.5, 0.05);
        assert_eq!(s.len(), 1);
        assert_eq!(s[0].index, 2);
        assert!((s[0].overshoot - 0.3).abs() < 1e-12);
        // |y - r| > 0.1 last at sample 4 (0.2): settled from sample 5, 3 samples after the step
        assert!((s[0].settling_time.unwrap() - 0.3).abs() < 1e-12);
        assert!((overshoot(&r, &y, 0.5) - 0.3).abs() < 1e-12);
        // a downward step measures overshoot below the new level
        let r2 = [2.0, 1.0, 1.0, 1.0];
        let y2 = [2.0, 0.8, 1.0, 1.0];
        assert!((overshoot(&r2, &y2, 0.5) - 0.2).abs() < 1e-12);
        // never settles: the last sample is outside the band
        let y3 = [1.0, 1.0, 1.5, 2.3, 2.2, 2.04, 2.0, 1.5];
        assert_eq!(settling_time(&r, &y3, 0.1, 0.5, 0.05), None);
    }

    #[test]
    fn settling_with_preview_ignores_the_lead_before_the_next_step() {
        // up at sample 2, down at sample 8; the output leaves early, at sample 7
        let r = [1.0, 1.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 1.0, 1.0, 1.0];
        let y = [1.0, 1.0, 1.5, 2.0, 2.0, 2.0, 2.0, 1.6, 1.2, 1.1, 1.0];
        assert_eq!(settling_time(&r, &y, 0.1, 0.5, 0.05), None);
        let t = settling_time_with_preview(&r, &y, 0.1, 0.5, 0.05, 1).unwrap();
        // the up-step settles one sample after it, the down-step two
        assert!((t - 0.2).abs() < 1e-12, "{t}");
        // a step that settles only in the lead never settles
        let late = [1.0, 1.0, 1.5, 1.5, 1.5, 1.5, 1.5, 2.0, 1.2, 1.0, 1.0];
        assert_eq!(
            settling_time_with_preview(&r, &late, 0.1, 0.5, 0.05, 1),
            None
        );
    }

    #[test]
    fn timing_percentiles_by_nearest_rank() {
        let t: Vec<Duration> = (1..=200).map(Duration::from_micros).collect();
        let s = TimingStats::of(&t);
        assert_eq!(s.count, 200);
        assert!((s.median - 100.5e-6).abs() < 1e-12);
        assert!((s.p99 - 198e-6).abs() < 1e-12);
        assert!((s.max - 200e-6).abs() < 1e-12);
    }
}
