//! Hardware layer: the EZHR17EN protocol from EZHR17EN.md (framing, status bytes, error
//! codes, split/concatenated/garbled replies), the virtual boards' command subset and
//! error codes, the simulated mechanism's hard stop, and fault specifications.

use hotspot::geometry::{Corner, Geometry};
use hotspot::hardware::protocol::{
    frame, parse_commands, run_frame, Address, Command, DriverError, Reply, ReplyParser, Status,
};
use hotspot::hardware::sim::board::SimBoard;
use hotspot::hardware::sim::faults::FaultSpec;
use hotspot::hardware::sim::{SimConfig, SimWorld};
use hotspot::rig::Rig;

#[test]
fn frames_match_the_manual() {
    let bytes = frame(Address::Board(2), &[Command::Velocity(1200), Command::MoveTo(51234)], true);
    assert_eq!(bytes, b"/2V1200A51234R\r\n");
    assert_eq!(run_frame(Address::All), b"/_R\r\n");
    assert_eq!(frame(Address::All, &[Command::Terminate], false), b"/_T\r\n");
    assert_eq!(frame(Address::Board(3), &[Command::QueryEncoder], false), b"/3?8\r\n");
    assert_eq!(frame(Address::All, &[Command::Baud(115200)], true), b"/_b115200R\r\n");
    assert_eq!(Address::Board(10).to_char(), 'A');
    assert_eq!(Address::Board(16).to_char(), 'G');
    assert_eq!(Address::from_char('G'), Some(Address::Board(16)));
    assert_eq!(Address::from_char('H'), None);
}

#[test]
fn reference_startup_string_parses_and_round_trips() {
    let text = "n0m50h50L400aC200ac5aE1280au1z400000n8R";
    let (commands, run) = parse_commands(text).unwrap();
    assert!(run);
    assert_eq!(
        commands,
        vec![
            Command::Mode(0),
            Command::MoveCurrent(50),
            Command::HoldCurrent(50),
            Command::Acceleration(400),
            Command::CoarseDeadband(200),
            Command::FineDeadband(5),
            Command::EncoderRatio(1280),
            Command::StallRetries(1),
            Command::SetPosition(400000),
            Command::Mode(8),
        ]
    );
    let rebuilt = frame(Address::Board(1), &commands, true);
    assert_eq!(rebuilt, format!("/1{text}\r\n").into_bytes());
    assert_eq!(parse_commands("A-20"), Ok((vec![Command::MoveTo(-20)], false)));
    assert_eq!(parse_commands("X12"), Err(DriverError::BadCommand));
    assert_eq!(parse_commands("RV1"), Err(DriverError::BadCommand), "R must end the string");
    assert_eq!(parse_commands("V-5"), Err(DriverError::OperandOutOfRange));
}

#[test]
fn status_bytes_from_the_manual() {
    // 0x60 = '`' = ready, no error; 0x40 = '@' = busy, no error.
    assert_eq!(Status::from_byte(0x60), Some(Status { ready: true, error: None }));
    assert_eq!(Status::from_byte(b'@'), Some(Status { ready: false, error: None }));
    let codes = [
        (1, DriverError::Init),
        (2, DriverError::BadCommand),
        (3, DriverError::OperandOutOfRange),
        (5, DriverError::InternalCommunications),
        (7, DriverError::NotInitialised),
        (9, DriverError::Overload),
        (11, DriverError::MoveNotAllowed),
        (15, DriverError::CommandOverflow),
    ];
    for (code, error) in codes {
        let status = Status::from_byte(0x60 | code).unwrap();
        assert_eq!(status, Status { ready: true, error: Some(error) });
        assert_eq!(status.to_byte(), 0x60 | code);
        assert!(!Status::from_byte(0x40 | code).unwrap().ready);
    }
    assert_eq!(Status::from_byte(0x20), None, "bit 6 must be set");
}

fn reply(status: u8, payload: &str) -> Vec<u8> {
    let mut bytes = vec![b'/', b'0', status];
    bytes.extend_from_slice(payload.as_bytes());
    bytes.extend_from_slice(&[0x03, b'\r', b'\n']);
    bytes
}

#[test]
fn parser_handles_turnaround_byte_garbage_and_negative_payloads() {
    let mut parser = ReplyParser::new();
    let mut bytes = vec![0xff, 0x00, 0x13, b'/', b'x'];
    bytes.extend(reply(0x60, "-1234"));
    parser.push(&bytes);
    let r = parser.next_reply().unwrap();
    assert_eq!(r.status, Status { ready: true, error: None });
    assert_eq!(r.integer(), Some(-1234));
    assert!(parser.next_reply().is_none());
    assert_eq!(parser.skipped(), 4, "0xFF is the turnaround byte, not garbage");
}

#[test]
fn parser_reassembles_replies_split_across_reads() {
    let bytes: Vec<u8> = [vec![0xff], reply(0x40, "400000")].concat();
    let mut parser = ReplyParser::new();
    for (i, byte) in bytes.iter().enumerate() {
        parser.push(std::slice::from_ref(byte));
        let got = parser.next_reply();
        if i + 1 < bytes.len() - 2 {
            assert!(got.is_none(), "reply complete too early at byte {i}");
        } else if let Some(r) = got {
            assert_eq!(r.integer(), Some(400000));
            assert!(!r.status.ready);
            return;
        }
    }
    panic!("reply never completed");
}

#[test]
fn parser_separates_concatenated_replies() {
    let mut parser = ReplyParser::new();
    let bytes = [reply(0x60, "1"), vec![0xff], reply(0x69, ""), reply(0x6f, ""), reply(0x60, "77")].concat();
    parser.push(&bytes);
    let replies: Vec<Reply> = std::iter::from_fn(|| parser.next_reply()).collect();
    assert_eq!(replies.len(), 4);
    assert_eq!(replies[0].integer(), Some(1));
    assert_eq!(replies[1].status.error, Some(DriverError::Overload));
    assert_eq!(replies[2].status.error, Some(DriverError::CommandOverflow));
    assert_eq!(replies[3].integer(), Some(77));
}

#[test]
fn parser_rejects_frames_that_only_look_like_replies() {
    let mut parser = ReplyParser::new();
    // "/0" followed by a byte without bit 6 is not a status; nor is a payload with '/'.
    let bytes = [b"/0\x10junk".to_vec(), b"/0`/0`".to_vec(), reply(0x60, "5")].concat();
    parser.push(&bytes);
    let r = parser.next_reply().unwrap();
    assert_eq!(r.integer(), Some(5));
    assert!(parser.next_reply().is_none());
}

#[test]
fn reply_bytes_round_trip_through_the_parser() {
    let original =
        Reply { status: Status { ready: false, error: Some(DriverError::OperandOutOfRange) }, payload: "42".into() };
    let mut parser = ReplyParser::new();
    parser.push(&original.to_bytes());
    assert_eq!(parser.next_reply(), Some(original));
}

#[test]
fn board_reports_its_error_codes() {
    let mut board = SimBoard::new(1, 1000.0, 0.0);
    let t = 0.0;
    assert_eq!(board.receive("X1R", t, 1000.0).status.error, Some(DriverError::BadCommand));
    // Reported once, then cleared.
    assert_eq!(board.receive("Q", t, 1000.0).status.error, None);
    assert_eq!(board.receive("m150R", t, 1000.0).status.error, Some(DriverError::OperandOutOfRange));
    assert_eq!(board.receive("P0R", t, 1000.0).status.error, Some(DriverError::MoveNotAllowed));
    // Encoder mode on, then a move; while it runs a new move is a command overflow.
    let started = board.receive("aE1280n8V1000A5000R", t, 1000.0).status;
    assert_eq!(started, Status { ready: false, error: None }, "a reply to a move shows the board busy");
    let busy = board.receive("Q", 0.5, 1000.0);
    assert!(!busy.status.ready);
    assert_eq!(board.receive("A0R", 0.5, 1000.0).status.error, Some(DriverError::CommandOverflow));
    // Queries still answer while busy.
    assert_eq!(board.receive("?8", 0.5, 1234.0).integer(), Some(234));
    // The move never happened physically (shaft still at 1000 ticks = count 0): overload.
    board.finish_if_done(10.0, 1000.0);
    assert_eq!(board.receive("Q", 10.0, 1000.0).status, Status { ready: true, error: Some(DriverError::Overload) });
}

#[test]
fn stored_strings_run_on_all_call_r() {
    let geometry = Geometry::preset("K1").unwrap();
    let config = SimConfig { geometry, rig: Rig::default(), faults: FaultSpec::default(), seed: 3 };
    let mut world = SimWorld::new(&config, 0.0);
    let start = world.true_center();
    let send = |world: &mut SimWorld, text: &str, t: f64| world.receive_stepper(text.as_bytes(), 9600, t);
    send(&mut world, "/_aE1280n8m50h50R\r\n", 0.0);
    // Load a retraction on the sw board (address 3) without R: nothing moves yet.
    send(&mut world, "/3V20000D2000\r\n", 0.1);
    world.update(1.0);
    assert!((world.true_center() - start).norm() < 1e-12);
    send(&mut world, "/_R\r\n", 1.0);
    world.update(5.0);
    let moved = world.true_center() - start;
    assert!(moved.x < 0.0 && moved.y < 0.0, "retracting sw pulls the raft toward sw: {moved:?}");
    // Replies only to addressed frames, never to all-call.
    world.take_stepper_output(10.0);
    send(&mut world, "/_Q\r\n", 10.0);
    assert_eq!(world.take_stepper_output(11.0).len(), 0);
    send(&mut world, "/3Q\r\n", 11.0);
    assert!(!world.take_stepper_output(12.0).is_empty());
}

#[test]
fn retraction_stops_at_the_hard_stop() {
    let geometry = Geometry::preset("K1").unwrap();
    let config = SimConfig { geometry: geometry.clone(), rig: Rig::default(), faults: FaultSpec::default(), seed: 3 };
    let mut world = SimWorld::new(&config, 0.0);
    let send = |world: &mut SimWorld, text: &str, t: f64| world.receive_stepper(text.as_bytes(), 9600, t);
    send(&mut world, "/_aE1280n8m0h0R\r\n", 0.0);
    send(&mut world, "/3m50h50V20000D400000R\r\n", 0.0);
    world.update(100.0);
    world.take_stepper_output(100.0);
    // The sw raft eyelet sits on the sw frame eyelet; the encoder reads the stop count.
    let eyelet = geometry.raft_eyelet(Corner::Sw, world.true_center());
    assert!((eyelet - geometry.frame_eyelet(Corner::Sw)).norm() < 1e-9);
    send(&mut world, "/3?8\r\n", 100.0);
    let mut parser = ReplyParser::new();
    parser.push(&world.take_stepper_output(101.0));
    let count = parser.next_reply().unwrap().integer().unwrap();
    assert_eq!(count, world.hard_stop_counts()[Corner::Sw.index()].round() as i64);
}

#[test]
fn wrong_baud_rate_is_noise() {
    let geometry = Geometry::preset("K1").unwrap();
    let config = SimConfig { geometry, rig: Rig::default(), faults: FaultSpec::default(), seed: 3 };
    let mut world = SimWorld::new(&config, 0.0);
    world.receive_stepper(b"/3Q\r\n", 115200, 0.0);
    assert!(world.take_stepper_output(1.0).is_empty(), "boards power up at 9600");
    world.receive_stepper(b"/_b115200R\r\n", 9600, 1.0);
    assert_eq!(world.bus_baud(), 115200);
    world.receive_stepper(b"/3Q\r\n", 115200, 2.0);
    assert!(!world.take_stepper_output(3.0).is_empty());
}

#[test]
fn fault_specs_parse_and_print() {
    let spec: FaultSpec = "drop=0.01,garbage=0.01,delay=0.2,stall=sw@30,dead=ne@50".parse().unwrap();
    assert_eq!(spec.drop, 0.01);
    assert_eq!(spec.stall.unwrap().corner, Corner::Sw);
    assert_eq!(spec.stall.unwrap().after_dwells, 30);
    assert_eq!(spec.dead.unwrap().corner, Corner::Ne);
    assert_eq!(spec.to_string(), "drop=0.01,garbage=0.01,delay=0.2,stall=sw@30,dead=ne@50");
    assert!("drop=2".parse::<FaultSpec>().unwrap_err().contains("probability"));
    assert!("stall=xx@3".parse::<FaultSpec>().unwrap_err().contains("unknown corner"));
    assert!("melt=1".parse::<FaultSpec>().unwrap_err().contains("unknown fault"));
}

#[test]
fn the_footprint_drawn_on_maps_is_the_outermost_lit_ring() {
    use hotspot::hardware::emitter::{lit_ring_radius, INNER_RING_RADIUS, OUTER_RING_RADIUS};
    assert_eq!(lit_ring_radius(0b001), None, "the centre alone is a point source");
    assert_eq!(lit_ring_radius(0b011), Some(INNER_RING_RADIUS));
    assert_eq!(lit_ring_radius(0b101), Some(OUTER_RING_RADIUS));
    assert_eq!(lit_ring_radius(0b111), Some(OUTER_RING_RADIUS));
}
