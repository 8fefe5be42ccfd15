//! A scripted high level for evaluation (`goalrl eval --route`): x-y waypoints handed to πR in
//! order, in place of πS's, each within πS's own offset bound of the Ant. It tells a πR that
//! cannot carry out a route (push a block aside, walk round a wall) from a πS that never asks
//! for one. A diagnostic only: the route is drawn from the maze's layout, which the protocol's
//! agents never see.

use crate::body::EnvError;

#[derive(Clone, Debug, PartialEq)]
pub struct Route {
    /// The waypoints, in x-y.
    pub points: Vec<[f32; 2]>,
    /// The Ant moves on to the next waypoint once within this distance of the current one.
    pub radius: f32,
    /// Each goal lies within this offset of the Ant per axis (πS's `setter_td3.max_offset`).
    pub max_offset: f32,
}

impl Route {
    /// Parses `"x,y;x,y;…"` (at least one point, every value finite).
    pub fn parse(text: &str, radius: f32, max_offset: f32) -> Result<Self, EnvError> {
        let bad = |why: String| Err(EnvError::Config(format!("--route {text:?}: {why}")));
        if !(radius > 0.0 && max_offset > 0.0) {
            return bad(format!(
                "the radius ({radius}) and the offset bound ({max_offset}) must be positive"
            ));
        }
        let mut points = Vec::new();
        for (i, p) in text.split(';').map(str::trim).filter(|p| !p.is_empty()).enumerate() {
            let v: Vec<f32> = match p.split(',').map(|x| x.trim().parse::<f32>()).collect() {
                Ok(v) => v,
                Err(e) => return bad(format!("waypoint {} ({p:?}): {e}", i + 1)),
            };
            match v[..] {
                [x, y] if x.is_finite() && y.is_finite() => points.push([x, y]),
                _ => return bad(format!("waypoint {} ({p:?}) is not two finite numbers x,y", i + 1)),
            }
        }
        if points.is_empty() {
            return bad("no waypoints".into());
        }
        Ok(Self { points, radius, max_offset })
    }

    /// The goal for an Ant at `z` (x-y first) that is at waypoint `at` of the route: moves `at` on
    /// past every waypoint within the radius (never past the last), then sets x-y of `goal` to
    /// the waypoint, clipped to the offset bound from `z`. Axes beyond x-y keep πS's goal.
    pub fn steer(&self, at: &mut usize, z: &[f32], goal: &mut [f32]) {
        let dist = |p: &[f32; 2]| ((p[0] - z[0]).powi(2) + (p[1] - z[1]).powi(2)).sqrt();
        while *at + 1 < self.points.len() && dist(&self.points[*at]) < self.radius {
            *at += 1;
        }
        let p = self.points[*at];
        for d in 0..2 {
            goal[d] = z[d] + (p[d] - z[d]).clamp(-self.max_offset, self.max_offset);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_route_is_parsed_and_bad_ones_are_named() {
        let r = Route::parse("-8,0; -8, 8;0,19", 2.0, 10.0).unwrap();
        assert_eq!(r.points, vec![[-8.0, 0.0], [-8.0, 8.0], [0.0, 19.0]]);
        for (text, says) in [
            ("", "no waypoints"),
            ("1,2;3", "waypoint 2 (\"3\")"),
            ("1,2,3", "waypoint 1"),
            ("a,1", "waypoint 1 (\"a,1\")"),
            ("1,inf", "two finite numbers"),
        ] {
            let e = Route::parse(text, 2.0, 10.0).unwrap_err().to_string();
            assert!(e.contains(says), "{text:?}: {e}");
        }
        assert!(Route::parse("1,2", 0.0, 10.0).unwrap_err().to_string().contains("must be positive"));
    }

    #[test]
    fn the_route_moves_on_within_its_radius_and_clips_goals_to_the_offset_bound() {
        let r = Route::parse("-8,0;-8,8;0,19", 2.0, 5.0).unwrap();
        let (mut at, mut goal) = (0, vec![0.0, 0.0, 4.5]);
        // Far from the first waypoint: towards it, 5 at most along each axis; the height kept.
        r.steer(&mut at, &[0.0, 0.0, 4.4], &mut goal);
        assert_eq!((at, goal.clone()), (0, vec![-5.0, 0.0, 4.5]));
        // Within 2 of it: on to the second, and nearer than the bound, the waypoint itself.
        r.steer(&mut at, &[-7.0, 1.0, 4.4], &mut goal);
        assert_eq!((at, goal.clone()), (1, vec![-8.0, 6.0, 4.5]));
        // Past several at once, and never beyond the last.
        r.steer(&mut at, &[-8.0, 8.5, 4.4], &mut goal);
        assert_eq!(at, 2);
        r.steer(&mut at, &[0.0, 19.0, 4.4], &mut goal);
        assert_eq!((at, goal), (2, vec![0.0, 19.0, 4.5]));
    }
}
