//! Heartbeat (0x700 + node): producer for the master's own, consumer for the drives'.

use std::time::{Duration, Instant};

use super::nmt::NmtState;
use super::{exact, Cob, DecodeError, NodeId};
use crate::frame::Frame;

/// The heartbeat (or, with [`NmtState::BootUp`], boot-up) frame of `node`.
pub fn encode_heartbeat(node: NodeId, state: NmtState) -> Frame {
    Frame::with_payload(Cob::Heartbeat(node).id(), [state as u8])
}

/// Decodes a heartbeat frame into its node and NMT state.
pub fn decode_heartbeat(frame: &Frame) -> Result<(NodeId, NmtState), DecodeError> {
    let cob_id = frame.id().raw();
    let Some(Cob::Heartbeat(node)) = Cob::classify(frame.id()) else {
        return Err(DecodeError::UnexpectedCobId(cob_id));
    };
    let [b] = exact::<1>(frame)?;
    let state =
        NmtState::from_byte(b).ok_or(DecodeError::InvalidValue { cob_id, field: "NMT state", value: b.into() })?;
    Ok((node, state))
}

/// Sends one node's heartbeat every `period` (object 0x1017 on a drive).
#[derive(Clone, Copy, Debug)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Duration,
    next_due: Option<Instant>,
}

impl HeartbeatProducer {
    /// A producer for `node`; the first call to [`poll`](Self::poll) sends at once.
    pub const fn new(node: NodeId, period: Duration) -> Self {
        Self { node, period, next_due: None }
    }

    /// How often it beats.
    pub const fn period(&self) -> Duration {
        self.period
    }

    /// The node this producer speaks for.
    pub const fn node(&self) -> NodeId {
        self.node
    }

    /// The heartbeat frame if one is due at `now`.
    pub fn poll(&mut self, now: Instant, state: NmtState) -> Option<Frame> {
        match self.next_due {
            Some(due) if now < due => None,
            due => {
                // Keep the phase unless we fell a whole period behind (then restart from now).
                let next = due.map_or(now, |d| d + self.period);
                self.next_due = Some(if next <= now { now + self.period } else { next });
                Some(encode_heartbeat(self.node, state))
            }
        }
    }
}

/// What the consumer knows about one monitored node.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NodeHealth {
    /// No heartbeat yet: monitoring starts with the first one (CiA 301).
    NotSeen,
    /// Heard within its consumer time, last in this state.
    Alive(NmtState),
    /// Silent for longer than its consumer time.
    Lost,
}

#[derive(Clone, Copy, Debug)]
struct Monitored {
    node: NodeId,
    timeout: Duration,
    last_seen: Option<Instant>,
    state: Option<NmtState>,
    lost: bool,
}

/// Monitors the heartbeats of `N` nodes, each with its own consumer time (object 0x1016 on
/// the master side). Fixed size, no allocation.
#[derive(Clone, Copy, Debug)]
pub struct HeartbeatConsumer<const N: usize> {
    nodes: [Monitored; N],
}

impl<const N: usize> HeartbeatConsumer<N> {
    /// Monitors each `(node, consumer time)`.
    pub fn new(nodes: [(NodeId, Duration); N]) -> Self {
        Self {
            nodes: nodes.map(|(node, timeout)| Monitored { node, timeout, last_seen: None, state: None, lost: false }),
        }
    }

    /// Records a heartbeat from `node` at `now`. Returns `false` (and changes nothing) if the
    /// node is not monitored.
    pub fn observe(&mut self, node: NodeId, state: NmtState, now: Instant) -> bool {
        match self.nodes.iter_mut().find(|m| m.node == node) {
            Some(m) => {
                m.last_seen = Some(now);
                m.state = Some(state);
                m.lost = false;
                true
            }
            None => false,
        }
    }

    /// Counts other proof of life of `node` at `now` (a PDO it answered a SYNC with) as its
    /// heartbeat, where it has sent one before: its NMT state stays the last one reported.
    pub fn refresh(&mut self, node: NodeId, now: Instant) {
        if let Some(m) = self.nodes.iter_mut().find(|m| m.node == node && m.state.is_some()) {
            m.last_seen = Some(now);
            m.lost = false;
        }
    }

    /// Marks nodes silent for longer than their consumer time as lost and yields those that
    /// became lost in this call (each loss is reported once, until the node is heard again).
    pub fn check(&mut self, now: Instant) -> impl Iterator<Item = NodeId> + '_ {
        self.nodes.iter_mut().filter_map(move |m| {
            let expired = m.last_seen.is_some_and(|t| now.saturating_duration_since(t) > m.timeout);
            if expired && !m.lost {
                m.lost = true;
                Some(m.node)
            } else {
                None
            }
        })
    }

    /// The current health of `node` (`None` if not monitored), as of the last
    /// [`check`](Self::check).
    pub fn health(&self, node: NodeId) -> Option<NodeHealth> {
        self.nodes.iter().find(|m| m.node == node).map(|m| match (m.lost, m.state) {
            (true, _) => NodeHealth::Lost,
            (false, Some(s)) => NodeHealth::Alive(s),
            (false, None) => NodeHealth::NotSeen,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn other_proof_of_life_keeps_a_node_that_has_heartbeated_alive() {
        let node = NodeId::new(3).unwrap();
        let t0 = Instant::now();
        let mut consumer = HeartbeatConsumer::new([(node, Duration::from_millis(100))]);
        // Before its first heartbeat a PDO does not make it seen.
        consumer.refresh(node, t0);
        assert_eq!(consumer.health(node), Some(NodeHealth::NotSeen));
        consumer.observe(node, NmtState::Operational, t0);
        consumer.refresh(node, t0 + Duration::from_millis(90));
        assert_eq!(consumer.check(t0 + Duration::from_millis(150)).count(), 0);
        assert_eq!(consumer.health(node), Some(NodeHealth::Alive(NmtState::Operational)));
        assert_eq!(consumer.check(t0 + Duration::from_millis(200)).collect::<Vec<_>>(), [node]);
        // And brings a lost one back, as its heartbeat would.
        consumer.refresh(node, t0 + Duration::from_millis(210));
        assert_eq!(consumer.health(node), Some(NodeHealth::Alive(NmtState::Operational)));
    }

    fn n(raw: u8) -> NodeId {
        NodeId::new(raw).unwrap()
    }

    #[test]
    fn heartbeat_codec() {
        let f = encode_heartbeat(n(1), NmtState::BootUp);
        assert_eq!((f.id().raw(), f.data()), (0x701, &[0u8][..]));
        assert_eq!(decode_heartbeat(&f), Ok((n(1), NmtState::BootUp)));
        assert!(decode_heartbeat(&Frame::from_raw(0x702, &[0x33]).unwrap()).is_err());
        assert!(decode_heartbeat(&Frame::from_raw(0x702, &[5, 0]).unwrap()).is_err());
    }

    #[test]
    fn producer_keeps_its_period() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut p = HeartbeatProducer::new(n(127), ms(100));
        assert!(p.poll(t0, NmtState::Operational).is_some());
        assert!(p.poll(t0 + ms(99), NmtState::Operational).is_none());
        assert!(p.poll(t0 + ms(101), NmtState::Operational).is_some());
        assert!(p.poll(t0 + ms(199), NmtState::Operational).is_none());
        assert!(p.poll(t0 + ms(200), NmtState::Operational).is_some());
    }

    #[test]
    fn consumer_reports_a_loss_once_after_the_consumer_time() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut c = HeartbeatConsumer::new([(n(1), ms(50)), (n(2), ms(80))]);
        assert_eq!(c.health(n(1)), Some(NodeHealth::NotSeen));
        assert!(c.observe(n(1), NmtState::BootUp, t0));
        assert!(c.observe(n(2), NmtState::PreOperational, t0));
        assert!(!c.observe(n(9), NmtState::Operational, t0));
        assert_eq!(c.check(t0 + ms(50)).count(), 0);
        assert_eq!(c.check(t0 + ms(51)).collect::<Vec<_>>(), [n(1)]);
        assert_eq!(c.check(t0 + ms(60)).count(), 0, "reported once");
        assert_eq!(c.health(n(1)), Some(NodeHealth::Lost));
        assert_eq!(c.health(n(2)), Some(NodeHealth::Alive(NmtState::PreOperational)));
        assert_eq!(c.check(t0 + ms(81)).collect::<Vec<_>>(), [n(2)]);
        c.observe(n(1), NmtState::Operational, t0 + ms(90));
        assert_eq!(c.health(n(1)), Some(NodeHealth::Alive(NmtState::Operational)));
    }
}
