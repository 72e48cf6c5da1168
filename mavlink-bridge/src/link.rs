//! MAVLink over UDP, one peer per socket.
//!
//! Framing, CRC, typed messages and MAVLink 2 signing come from the
//! `mavlink` crate (common dialect). The socket is ours, so that reads never
//! block, every datagram is accounted for, and the peer address is only
//! learned from frames that pass every check (a stray datagram cannot
//! redirect the link).
//!
//! Two ends, as in PX4's SITL: the vehicle sends first to a known address
//! ([`Link::udpout`]); the ground side listens ([`Link::udpin`]) and answers
//! the address it last heard a valid frame from (it cannot send before).

use mavlink::dialects::common::MavMessage;
use mavlink::{
    MAVLinkMessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message, SigningConfig,
    SigningData,
};
use serde::Serialize;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::path::Path;

/// Largest datagram read (a MAVLink 2 frame is at most 280 bytes; several
/// may share a datagram).
pub const MAX_DATAGRAM: usize = 2048;

/// `incompat_flags` bit of a signed MAVLink 2 frame.
const IFLAG_SIGNED: u8 = 0x01;

/// What a link has seen and sent, for reports.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct LinkStats {
    /// Datagrams received.
    pub datagrams: u64,
    /// Frames that passed CRC and signing and decoded to a message.
    pub messages: u64,
    /// Datagrams without one valid frame: noise, truncated frames, and
    /// frames of messages outside the common dialect (whose CRC cannot be
    /// checked).
    pub garbage: u64,
    /// Valid frames whose payload does not decode (e.g. an enum value this
    /// dialect does not know).
    pub undecodable: u64,
    /// Frames refused because signing is on and they were unsigned
    /// (MAVLink 1 or unsigned MAVLink 2).
    pub unsigned_refused: u64,
    /// Signed frames whose signature or timestamp did not verify.
    pub bad_signature: u64,
    /// Valid messages from a system id this end does not talk to (counted
    /// by the caller with [`Link::count_foreign`]).
    pub foreign: u64,
    /// Valid messages this end does not act on (counted by the caller with
    /// [`Link::count_unhandled`]).
    pub unhandled: u64,
    /// Messages sent.
    pub sent: u64,
    /// Sends that failed (socket errors) or had no peer yet.
    pub send_failed: u64,
}

/// A message that passed every check.
#[derive(Clone, Debug)]
pub struct Received {
    /// Sender's system id, component id and sequence.
    pub header: MavHeader,
    /// The message.
    pub msg: MavMessage,
    /// MAVLink 1 or 2.
    pub version: MavlinkVersion,
}

/// A frame that passed CRC and signing but whose payload the common dialect
/// does not decode: typically a COMMAND_LONG or COMMAND_INT whose command id
/// is not in the dialect's enum. Kept so that the vehicle can still answer
/// it (with UNSUPPORTED).
#[derive(Clone, Debug)]
pub struct RawFrame {
    /// Sender's system id, component id and sequence.
    pub header: MavHeader,
    /// Message id.
    pub id: u32,
    /// Payload as received (MAVLink 2 trims trailing zeros).
    pub payload: Vec<u8>,
}

/// At most this many undecodable frames are kept between two
/// [`Link::take_undecodable`] calls (older ones are dropped, still counted).
pub const MAX_KEPT_UNDECODABLE: usize = 16;

/// A payload of the common dialect's wire format, encoded by hand (for
/// replies that the typed API cannot express, such as an ACK of an unknown
/// command id).
struct RawPayload {
    id: u32,
    bytes: Vec<u8>,
}

/// The dialect of [`RawPayload`]: the common dialect's CRC extras, payloads
/// copied as they are.
struct RawDialect;

impl mavlink::Dialect for RawDialect {
    type Message = RawPayload;
    type EncodeError = mavlink::error::EncoderError;

    fn message_id(&self, m: &Self::Message) -> u32 {
        m.id
    }

    fn extra_crc(&self, id: u32) -> Option<u8> {
        MavMessage::default_message_from_id(id).map(|_| MavMessage::extra_crc(id))
    }

    fn decode(
        &self,
        _v: MavlinkVersion,
        id: u32,
        _p: &[u8],
    ) -> Result<Self::Message, mavlink::error::ParserError> {
        Err(mavlink::error::ParserError::UnknownMessage { id })
    }

    fn encode(
        &self,
        _v: MavlinkVersion,
        m: &Self::Message,
        out: &mut [u8],
    ) -> Result<usize, Self::EncodeError> {
        if m.bytes.len() > out.len() {
            return Err(mavlink::error::EncoderError::InvalidPayloadSize {
                id: m.id,
                maximum: out.len(),
                actual: m.bytes.len(),
            });
        }
        out[..m.bytes.len()].copy_from_slice(&m.bytes);
        // MAVLink 2 payload truncation: trailing zeros are not sent.
        let mut n = m.bytes.len();
        while n > 1 && out[n - 1] == 0 {
            n -= 1;
        }
        Ok(n)
    }
}

/// Reading a signing key file failed.
#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    /// The file could not be read.
    #[error("cannot read signing key {path}: {err}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        err: io::Error,
    },
    /// The content is neither 32 raw bytes nor 64 hex digits.
    #[error("signing key {0}: expected 32 raw bytes or 64 hex digits")]
    Format(String),
}

/// Reads a MAVLink 2 signing key: a file of exactly 32 bytes, or of 64 hex
/// digits (surrounding whitespace ignored).
pub fn read_signing_key(path: &Path) -> Result<[u8; 32], KeyError> {
    let bytes = std::fs::read(path).map_err(|err| KeyError::Io {
        path: path.display().to_string(),
        err,
    })?;
    let bad = || KeyError::Format(path.display().to_string());
    if bytes.len() == 32 {
        let mut k = [0u8; 32];
        k.copy_from_slice(&bytes);
        return Ok(k);
    }
    let text = std::str::from_utf8(&bytes).map_err(|_| bad())?.trim();
    if text.len() != 64 || !text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(bad());
    }
    let mut k = [0u8; 32];
    for (i, byte) in k.iter_mut().enumerate() {
        *byte = u8::from_str_radix(&text[2 * i..2 * i + 2], 16).map_err(|_| bad())?;
    }
    Ok(k)
}

/// One UDP MAVLink endpoint talking to one peer.
pub struct Link {
    socket: UdpSocket,
    peer: Option<SocketAddr>,
    learn_peer: bool,
    signing: Option<SigningData>,
    header: MavHeader,
    version: MavlinkVersion,
    stats: LinkStats,
    buf: Vec<u8>,
    out: Vec<u8>,
    undecodable: Vec<RawFrame>,
}

impl std::fmt::Debug for Link {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Link")
            .field("local", &self.socket.local_addr().ok())
            .field("peer", &self.peer)
            .field("system_id", &self.header.system_id)
            .field("signing", &self.signing.is_some())
            .field("stats", &self.stats)
            .finish()
    }
}

impl Link {
    /// An endpoint that sends to `dest` from an ephemeral local port (the
    /// vehicle side). Messages go out as system `sys`, component `comp`.
    pub fn udpout(dest: SocketAddr, sys: u8, comp: u8) -> io::Result<Self> {
        let bind: SocketAddr = if dest.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            "[::]:0".parse().expect("IPv6 any address")
        };
        let socket = UdpSocket::bind(bind)?;
        Self::new(socket, Some(dest), false, sys, comp)
    }

    /// An endpoint listening on `bind` (the ground side): it answers the
    /// address of the last valid frame it received.
    pub fn udpin(bind: SocketAddr, sys: u8, comp: u8) -> io::Result<Self> {
        let socket = UdpSocket::bind(bind)?;
        Self::new(socket, None, true, sys, comp)
    }

    fn new(
        socket: UdpSocket,
        peer: Option<SocketAddr>,
        learn_peer: bool,
        sys: u8,
        comp: u8,
    ) -> io::Result<Self> {
        socket.set_nonblocking(true)?;
        Ok(Link {
            socket,
            peer,
            learn_peer,
            signing: None,
            header: MavHeader {
                system_id: u32::from(sys),
                component_id: comp,
                sequence: 0,
            },
            version: MavlinkVersion::V2,
            stats: LinkStats::default(),
            buf: vec![0; MAX_DATAGRAM],
            out: Vec::with_capacity(mavlink::consts::MAX_FRAME_SIZE),
            undecodable: Vec::new(),
        })
    }

    /// Turns MAVLink 2 signing on: outgoing frames are signed with `key` on
    /// link `link_id`; incoming frames must carry a valid signature (unsigned
    /// and MAVLink 1 frames are refused and counted).
    pub fn with_signing(mut self, key: [u8; 32], link_id: u8) -> Self {
        self.signing = Some(SigningData::from_config(SigningConfig::new(
            key, link_id, true, false,
        )));
        self
    }

    /// Sends MAVLink 1 frames instead of MAVLink 2 (tests; signing needs 2).
    pub fn set_version(&mut self, v: MavlinkVersion) {
        self.version = v;
    }

    /// The local socket address.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The peer, once known.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    /// What the link has seen.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// Counts a valid message from a system this end does not talk to.
    pub fn count_foreign(&mut self) {
        self.stats.foreign += 1;
    }

    /// Counts a valid message this end does not act on.
    pub fn count_unhandled(&mut self) {
        self.stats.unhandled += 1;
    }

    /// Sends `msg`; `false` if there is no peer yet or the socket failed
    /// (counted, never fatal: UDP is lossy anyway).
    pub fn send(&mut self, msg: &MavMessage) -> bool {
        let Some(peer) = self.peer else {
            self.stats.send_failed += 1;
            return false;
        };
        self.out.clear();
        let res = mavlink::write_versioned_msg_signed(
            &mut self.out,
            self.version,
            self.header,
            msg,
            self.signing.as_ref(),
        );
        self.transmit(res.is_ok(), peer)
    }

    /// Sends the frame encoded into `self.out` (if `encoded`) and counts it;
    /// the sequence number advances either way, as a lost frame's would.
    fn transmit(&mut self, encoded: bool, peer: SocketAddr) -> bool {
        self.header.sequence = self.header.sequence.wrapping_add(1);
        let ok = encoded && self.socket.send_to(&self.out, peer).is_ok();
        if ok {
            self.stats.sent += 1;
        } else {
            self.stats.send_failed += 1;
        }
        ok
    }

    /// Reads every datagram waiting on the socket (never blocks) and
    /// appends the messages that pass every check to `out`. Returns the
    /// number appended.
    pub fn poll(&mut self, out: &mut Vec<Received>) -> usize {
        let before = out.len();
        loop {
            let (n, from) = match self.socket.recv_from(&mut self.buf) {
                Ok(x) => x,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                // ICMP port unreachable surfaces as ConnectionRefused on
                // some systems: the peer is not up yet. Nothing to read.
                Err(_) => break,
            };
            self.stats.datagrams += 1;
            let valid = self.decode_datagram(n, out);
            if valid > 0 && self.learn_peer {
                self.peer = Some(from);
            }
        }
        out.len() - before
    }

    /// Polls until at least one message arrives or `timeout` passes.
    pub fn recv_timeout(&mut self, timeout: std::time::Duration, out: &mut Vec<Received>) -> usize {
        let end = std::time::Instant::now() + timeout;
        loop {
            let n = self.poll(out);
            if n > 0 || std::time::Instant::now() >= end {
                return n;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
    }

    /// Decodes the frames of one datagram; returns how many passed.
    fn decode_datagram(&mut self, n: usize, out: &mut Vec<Received>) -> usize {
        let mut reader = MavlinkReader::new(&self.buf[..n]);
        let mut frames = 0usize;
        let mut valid = 0usize;
        while let Ok(raw) = reader.read_any_raw_message::<MavMessage>() {
            frames += 1;
            if let Some(sd) = &self.signing {
                match &raw {
                    MAVLinkMessageRaw::V1(_) => {
                        self.stats.unsigned_refused += 1;
                        continue;
                    }
                    MAVLinkMessageRaw::V2(r) => {
                        if r.incompatibility_flags() & IFLAG_SIGNED == 0 {
                            self.stats.unsigned_refused += 1;
                            continue;
                        }
                        if !sd.verify_signature(r) {
                            self.stats.bad_signature += 1;
                            continue;
                        }
                    }
                }
            }
            match MavMessage::parse(raw.version(), raw.message_id(), raw.payload()) {
                Ok(msg) => {
                    self.stats.messages += 1;
                    valid += 1;
                    out.push(Received {
                        header: MavHeader {
                            system_id: raw.system_id(),
                            component_id: raw.component_id(),
                            sequence: raw.sequence(),
                        },
                        msg,
                        version: raw.version(),
                    });
                }
                Err(_) => {
                    self.stats.undecodable += 1;
                    valid += 1;
                    if self.undecodable.len() == MAX_KEPT_UNDECODABLE {
                        self.undecodable.remove(0);
                    }
                    self.undecodable.push(RawFrame {
                        header: MavHeader {
                            system_id: raw.system_id(),
                            component_id: raw.component_id(),
                            sequence: raw.sequence(),
                        },
                        id: raw.message_id(),
                        payload: raw.payload().to_vec(),
                    });
                }
            }
        }
        if frames == 0 {
            self.stats.garbage += 1;
        }
        valid
    }

    /// The frames that passed CRC and signing but did not decode, since the
    /// last call.
    pub fn take_undecodable(&mut self) -> Vec<RawFrame> {
        std::mem::take(&mut self.undecodable)
    }

    /// Sends message `id` with a payload already in the common dialect's
    /// wire format (signed when signing is on). `false` if `id` is not in
    /// the dialect, there is no peer, or the socket failed.
    pub fn send_payload(&mut self, id: u32, payload: &[u8]) -> bool {
        let Some(peer) = self.peer else {
            self.stats.send_failed += 1;
            return false;
        };
        self.out.clear();
        let res = mavlink::write_versioned_msg_with_dialect_signed(
            &mut self.out,
            MavlinkVersion::V2,
            self.header,
            &RawDialect,
            &RawPayload {
                id,
                bytes: payload.to_vec(),
            },
            self.signing.as_ref(),
        );
        self.transmit(res.is_ok(), peer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;
    use std::time::Duration;

    fn pair() -> (Link, Link) {
        let ground = Link::udpin("127.0.0.1:0".parse().unwrap(), 255, 190).unwrap();
        let dest = ground.local_addr().unwrap();
        let vehicle = Link::udpout(dest, 1, 1).unwrap();
        (vehicle, ground)
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            ..Default::default()
        })
    }

    #[test]
    fn ground_answers_only_after_hearing_the_vehicle() {
        let (mut v, mut g) = pair();
        assert!(!g.send(&heartbeat()), "udpin has no peer yet");
        assert!(v.send(&heartbeat()));
        let mut got = Vec::new();
        assert_eq!(g.recv_timeout(Duration::from_secs(2), &mut got), 1);
        assert_eq!(got[0].header.system_id, 1);
        assert!(g.send(&heartbeat()));
        got.clear();
        assert_eq!(v.recv_timeout(Duration::from_secs(2), &mut got), 1);
        assert_eq!(got[0].header.system_id, 255);
    }

    #[test]
    fn garbage_does_not_steal_the_peer_and_is_counted() {
        let (mut v, mut g) = pair();
        v.send(&heartbeat());
        let mut got = Vec::new();
        g.recv_timeout(Duration::from_secs(2), &mut got);
        let peer = g.peer();
        let noise = UdpSocket::bind("127.0.0.1:0").unwrap();
        noise
            .send_to(b"\xfd\x09garbage-not-a-frame", g.local_addr().unwrap())
            .unwrap();
        std::thread::sleep(Duration::from_millis(50));
        got.clear();
        assert_eq!(g.poll(&mut got), 0);
        assert_eq!(g.stats().garbage, 1);
        assert_eq!(g.peer(), peer);
    }

    #[test]
    fn mavlink1_frames_are_accepted() {
        let (mut v, mut g) = pair();
        v.set_version(MavlinkVersion::V1);
        v.send(&heartbeat());
        let mut got = Vec::new();
        assert_eq!(g.recv_timeout(Duration::from_secs(2), &mut got), 1);
        assert_eq!(got[0].version, MavlinkVersion::V1);
    }

    #[test]
    fn signing_refuses_unsigned_and_wrong_keys() {
        let (v, g) = pair();
        let mut g = g.with_signing([7; 32], 0);
        // Unsigned.
        let mut v = v;
        v.send(&heartbeat());
        let mut got = Vec::new();
        g.recv_timeout(Duration::from_millis(300), &mut got);
        assert!(got.is_empty());
        assert_eq!(g.stats().unsigned_refused, 1);
        // Wrong key.
        let mut v = v.with_signing([8; 32], 0);
        v.send(&heartbeat());
        g.recv_timeout(Duration::from_millis(300), &mut got);
        assert!(got.is_empty());
        assert_eq!(g.stats().bad_signature, 1);
        // Right key.
        let mut v = v.with_signing([7; 32], 0);
        v.send(&heartbeat());
        assert_eq!(g.recv_timeout(Duration::from_secs(2), &mut got), 1);
    }

    #[test]
    fn unknown_command_ids_survive_as_raw_frames_and_can_be_acked() {
        let (mut v, mut g) = pair();
        v.send(&heartbeat());
        let mut got = Vec::new();
        g.recv_timeout(Duration::from_secs(2), &mut got);
        // A COMMAND_LONG with command id 31337 (not in the dialect).
        let mut p = [0u8; 33];
        p[28..30].copy_from_slice(&31337u16.to_le_bytes());
        p[30] = 1;
        p[31] = 1;
        assert!(g.send_payload(76, &p));
        got.clear();
        v.recv_timeout(Duration::from_millis(300), &mut got);
        assert!(got.is_empty(), "the enum value fails the typed parse");
        let raw = v.take_undecodable();
        assert_eq!(raw.len(), 1);
        assert_eq!(raw[0].id, 76);
        assert_eq!(
            u16::from_le_bytes([raw[0].payload[28], raw[0].payload[29]]),
            31337
        );
        // An ACK of it, with the raw command id, decodes on the other side
        // only as raw too; its bytes are right.
        let mut ack = [0u8; 3];
        ack[..2].copy_from_slice(&31337u16.to_le_bytes());
        ack[2] = 3;
        assert!(v.send_payload(77, &ack));
        std::thread::sleep(Duration::from_millis(50));
        g.poll(&mut got);
        let raw = g.take_undecodable();
        assert_eq!(raw.len(), 1);
        assert_eq!(&raw[0].payload[..3], &ack);
    }

    #[test]
    fn key_files() {
        let dir = std::env::temp_dir().join(format!("swp-key-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let raw = dir.join("raw.key");
        std::fs::write(&raw, [3u8; 32]).unwrap();
        assert_eq!(read_signing_key(&raw).unwrap(), [3u8; 32]);
        let hex = dir.join("hex.key");
        std::fs::write(&hex, format!("{}\n", "0a".repeat(32))).unwrap();
        assert_eq!(read_signing_key(&hex).unwrap(), [10u8; 32]);
        let bad = dir.join("bad.key");
        std::fs::write(&bad, "short").unwrap();
        assert!(matches!(read_signing_key(&bad), Err(KeyError::Format(_))));
        assert!(matches!(
            read_signing_key(&dir.join("missing")),
            Err(KeyError::Io { .. })
        ));
        std::fs::remove_dir_all(&dir).ok();
    }
}
