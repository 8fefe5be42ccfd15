//! Who may join a run from another host: a group that presents the run's secret, speaks this
//! protocol and runs this build gets a token and a block of actor ids; everyone else is refused
//! with the reason. A group that falls silent is marked lost (its late fragments are dropped);
//! one that rejoins under its name gets its ids back.

use crate::wire::{JoinReply, JoinRequest, Traffic};
use goalrl_protocol::PROTOCOL_VERSION;
use std::time::{Duration, Instant};

/// An admitted actor group.
#[derive(Clone, Debug)]
pub struct Group {
    pub name: String,
    pub token: String,
    pub first_actor: u32,
    pub actors: u32,
    pub last_heard: Instant,
    pub lost: bool,
    /// What the group last said it has sent and received (its heartbeat).
    pub traffic: Traffic,
}

/// The learner side's table of remote actor groups.
pub struct Admission {
    secret: String,
    build: String,
    spec: Vec<u8>,
    /// Remote actor ids are `first_id .. first_id + slots`.
    first_id: u32,
    slots: u32,
    pub groups: Vec<Group>,
    /// A group unheard of for this long is lost.
    pub silence: Duration,
}

impl Admission {
    pub fn new(secret: String, build: String, spec: Vec<u8>, first_id: u32, slots: u32) -> Self {
        let silence = Duration::from_secs(5);
        Self { secret, build, spec, first_id, slots, groups: Vec::new(), silence }
    }

    /// Answers a join request (and logs a refusal).
    pub fn join(&mut self, req: &JoinRequest, now: Instant) -> JoinReply {
        match self.admit(req, now) {
            Ok(g) => JoinReply::Admitted {
                token: g.token.clone(),
                first_actor: g.first_actor,
                spec: self.spec.clone(),
            },
            Err(why) => {
                tracing::warn!(group = %req.group, "refused a remote actor group: {why}");
                JoinReply::Refused(why)
            }
        }
    }

    fn admit(&mut self, req: &JoinRequest, now: Instant) -> Result<&Group, String> {
        // Compare the whole secret whatever its prefix, so timing tells nothing of it.
        let same = req.secret.len() == self.secret.len()
            && req.secret.bytes().zip(self.secret.bytes()).fold(0u8, |acc, (a, b)| acc | (a ^ b)) == 0;
        if !same {
            return Err(if req.secret.is_empty() { "no secret given" } else { "wrong secret" }.into());
        }
        if req.protocol != PROTOCOL_VERSION {
            return Err(format!("protocol {} against the learner's {PROTOCOL_VERSION}", req.protocol));
        }
        if req.build != self.build {
            return Err(format!("build {} against the learner's {}", req.build, self.build));
        }
        if req.actors == 0 {
            return Err("a group of 0 actors".into());
        }
        let token = new_token();
        let existing = self.groups.iter().position(|g| g.name == req.group);
        if let Some(i) = existing {
            let (lo, n) = (self.groups[i].first_actor, self.groups[i].actors);
            // A lost group's ids may have gone to another group meanwhile.
            let overlaps = self.groups.iter().enumerate().any(|(j, o)| {
                j != i && !o.lost && o.first_actor < lo + req.actors && lo < o.first_actor + o.actors
            });
            if req.actors <= n && !overlaps {
                let g = &mut self.groups[i];
                tracing::info!(group = %g.name, first_actor = g.first_actor, "remote actor group rejoined");
                // A new token: whatever the old incarnation still sends is dropped.
                (g.token, g.actors, g.last_heard, g.lost) = (token, req.actors, now, false);
                return Ok(&self.groups[i]);
            }
        }
        let first = self.free_block(req.actors, existing).ok_or_else(|| {
            format!(
                "no room for {} more actors: {} of {} remote actor ids are taken (run.remote_actors)",
                req.actors,
                self.groups.iter().filter(|g| !g.lost).map(|g| g.actors).sum::<u32>(),
                self.slots
            )
        })?;
        if let Some(i) = existing {
            self.groups.remove(i);
        }
        tracing::info!(group = %req.group, first_actor = first, actors = req.actors, "remote actor group admitted");
        self.groups.push(Group {
            name: req.group.clone(),
            token,
            first_actor: first,
            actors: req.actors,
            last_heard: now,
            lost: false,
            traffic: Traffic::default(),
        });
        Ok(self.groups.last().expect("just pushed"))
    }

    /// The lowest first id of `n` consecutive ids no live group holds (group `except` aside).
    fn free_block(&self, n: u32, except: Option<usize>) -> Option<u32> {
        let mut taken: Vec<(u32, u32)> = (self.groups.iter().enumerate())
            .filter(|(j, g)| !g.lost && Some(*j) != except)
            .map(|(_, g)| (g.first_actor, g.first_actor + g.actors))
            .collect();
        taken.sort();
        let mut at = self.first_id;
        for (a, b) in taken {
            if a >= at + n {
                break;
            }
            at = at.max(b);
        }
        (at + n <= self.first_id + self.slots).then_some(at)
    }

    /// The admitted, live group with this token; hearing from it keeps it alive.
    pub fn heard(&mut self, token: &str, now: Instant) -> Option<&Group> {
        let g = self.groups.iter_mut().find(|g| g.token == token && !g.lost)?;
        g.last_heard = now;
        Some(g)
    }

    /// A heartbeat from the group with this token: its traffic so far.
    pub fn report(&mut self, token: &str, traffic: Traffic) {
        if let Some(g) = self.groups.iter_mut().find(|g| g.token == token) {
            g.traffic = traffic;
        }
    }

    /// Marks groups silent for too long as lost; returns their names.
    pub fn expire(&mut self, now: Instant) -> Vec<String> {
        let mut lost = Vec::new();
        for g in self.groups.iter_mut().filter(|g| !g.lost) {
            if now.duration_since(g.last_heard) > self.silence {
                g.lost = true;
                lost.push(g.name.clone());
            }
        }
        lost
    }

    pub fn live_actors(&self) -> u32 {
        self.groups.iter().filter(|g| !g.lost).map(|g| g.actors).sum()
    }
}

/// 128 bits from the kernel's random source, hex: names a group's keys (and, twice, makes a
/// run's secret).
pub fn new_token() -> String {
    use std::io::Read;
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom").and_then(|mut f| f.read_exact(&mut b)).expect("reading /dev/urandom");
    b.iter().map(|x| format!("{x:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(secret: &str, group: &str, actors: u32) -> JoinRequest {
        JoinRequest {
            protocol: PROTOCOL_VERSION,
            build: "0.1.0-release".into(),
            secret: secret.into(),
            group: group.into(),
            actors,
        }
    }

    fn admission() -> Admission {
        Admission::new("s3cret".into(), "0.1.0-release".into(), vec![1, 2, 3], 2, 4)
    }

    #[test]
    fn only_the_right_secret_protocol_and_build_get_in() {
        let mut a = admission();
        let now = Instant::now();
        let refused = |r: JoinReply| match r {
            JoinReply::Refused(why) => why,
            JoinReply::Admitted { .. } => panic!("admitted"),
        };
        assert_eq!(refused(a.join(&req("", "g", 1), now)), "no secret given");
        assert_eq!(refused(a.join(&req("s3creT", "g", 1), now)), "wrong secret");
        assert_eq!(refused(a.join(&req("s3cret-longer", "g", 1), now)), "wrong secret");
        let mut other = req("s3cret", "g", 1);
        other.build = "0.1.0-debug".into();
        assert_eq!(refused(a.join(&other, now)), "build 0.1.0-debug against the learner's 0.1.0-release");
        other = req("s3cret", "g", 1);
        other.protocol = 1;
        assert!(refused(a.join(&other, now)).starts_with("protocol 1"));
        assert!(a.groups.is_empty());
        match a.join(&req("s3cret", "g", 2), now) {
            JoinReply::Admitted { first_actor, spec, token } => {
                assert_eq!((first_actor, spec), (2, vec![1, 2, 3]));
                assert_eq!(token.len(), 32);
            }
            JoinReply::Refused(why) => panic!("refused: {why}"),
        }
    }

    #[test]
    fn ids_are_handed_out_in_blocks_kept_on_rejoin_and_bounded() {
        let mut a = admission();
        let now = Instant::now();
        let first = |r| match r {
            JoinReply::Admitted { first_actor, token, .. } => (first_actor, token),
            JoinReply::Refused(why) => panic!("refused: {why}"),
        };
        let (fa, ta) = first(a.join(&req("s3cret", "a", 2), now));
        let (fb, _) = first(a.join(&req("s3cret", "b", 2), now));
        assert_eq!((fa, fb), (2, 4));
        // Full: ids 2..6 are all taken.
        assert!(
            matches!(a.join(&req("s3cret", "c", 1), now), JoinReply::Refused(w) if w.contains("no room"))
        );
        assert!(
            matches!(a.join(&req("s3cret", "b", 3), now), JoinReply::Refused(w) if w.contains("no room"))
        );
        let (fb, _) = first(a.join(&req("s3cret", "b", 2), now));
        assert_eq!(fb, 4);
        // Silence loses a group; its old token is no longer heard; rejoining gives its ids back.
        let later = now + Duration::from_secs(6);
        assert!(a.heard(&ta, now).is_some());
        a.heard(&a.groups[1].token.clone(), later);
        assert_eq!(a.expire(later), vec!["a".to_string()]);
        assert!(a.heard(&ta, later).is_none());
        assert_eq!(a.live_actors(), 2);
        let (fa2, ta2) = first(a.join(&req("s3cret", "a", 2), later));
        assert_eq!(fa2, 2);
        assert_ne!(ta2, ta);
        assert!(a.heard(&ta2, later).is_some());
        assert_eq!(a.live_actors(), 4);
        // A lost group's ids go to a newcomer; the lost one, rejoining, gets others (or none).
        let much_later = later + Duration::from_secs(6);
        a.heard(&ta2, much_later);
        assert_eq!(a.expire(much_later), vec!["b".to_string()]);
        let (fc, _) = first(a.join(&req("s3cret", "c", 2), much_later));
        assert_eq!(fc, 4);
        assert!(
            matches!(a.join(&req("s3cret", "b", 2), much_later), JoinReply::Refused(w) if w.contains("no room"))
        );
    }
}
