//! Faults through the closed loop (harness: `scenario_util`): the real
//! server and the real agent in a lock-step run of `straight-stop-restart`
//! (5 Hz, virtual clock), with damage injected while the target walks.
//!
//! - Corrupt frames: four frames in a row leave the agent damaged (two with
//!   their JPEG headers wiped, two cut in half); the server must count them
//!   and keep going, and the run must still meet the follow bounds.
//! - Serial noise: 5 % of the serial bytes, both ways, corrupted for 8 s of
//!   scenario time (the driver-level test's rate, docs/pioneer.md; most
//!   60-byte SIPs arrive damaged); the agent must keep its connection to the
//!   robot (no link loss) and the run must still meet the follow bounds. At
//!   this rate some SIPs carry two corrupted bytes whose changes cancel in
//!   ARCOS's 16-bit checksum; before the controller asked for two contact
//!   SIPs in a row, one such SIP with false bumper bits latched a safety stop
//!   in one of two measured runs (docs/simulation.md).
//!
//! The server-kill fault is in `scenario_follow` (real time). Skips loudly
//! without the model or the binaries.

mod scenario_util;

use scenario_util::{assert_ends_behind_the_stopped_target, follow_run, RunOptions};

#[test]
fn corrupt_frames_mid_run_are_counted_and_the_server_keeps_going() {
    // Frames 50-53: t = 10.0-10.6 s, the target walking. A damaged frame
    // gets no estimate, so the controller sees a 1 s gap, a safety stop.
    // The simulation knows it damaged them and lets virtual time run on at
    // once (before, each cost a 10 s lock-step timeout of wall time; the
    // same run in virtual time).
    let options = RunOptions {
        corrupt_frames: Some("50..54".into()),
        tag: "-corrupt",
        ..RunOptions::lock_step()
    };
    let Some(run) = follow_run("straight-stop-restart", &options) else {
        return;
    };
    assert!(
        run.agent_log.contains("4 frames damaged"),
        "the agent did not damage 4 frames:\n{}",
        run.agent_log
    );
    let server = "perception-server";
    assert!(
        run.counters.contains_key(server),
        "no server telemetry seen: {:?}",
        run.counters
    );
    let bad_jpeg = run.counter(server, "frames_bad_jpeg");
    let corrupt = run.counter(server, "payloads_corrupt");
    assert!(
        bad_jpeg >= 2 && corrupt >= 2,
        "the server did not count the damaged frames: frames_bad_jpeg {bad_jpeg}, payloads_corrupt {corrupt}: {:?}",
        run.counters.get(server)
    );
    // It kept going: the other frames were answered (two spare for a
    // machine so loaded that a frame outlasts the lock-step timeout).
    let frames = run.report.frames as u64;
    assert!(
        run.report.estimates as u64 + 4 + 2 >= frames,
        "{} estimates for {frames} frames",
        run.report.estimates
    );
    assert_ends_behind_the_stopped_target("corrupt frames", &run.report);
}

#[test]
fn serial_noise_mid_run_does_not_cost_the_agent_its_connection() {
    let options = RunOptions {
        serial_noise: Some("6..14@0.05".into()),
        tag: "-noise",
        ..RunOptions::lock_step()
    };
    let Some(run) = follow_run("straight-stop-restart", &options) else {
        return;
    };
    assert!(
        run.agent_log.contains("serial noise on"),
        "the noise was never switched on:\n{}",
        run.agent_log
    );
    // The noise was real: the simulated robot received damaged packets.
    let bad_checksums: u64 = run
        .agent_log
        .lines()
        .find_map(|l| {
            let rest = l.split("packets received, ").nth(1)?;
            rest.split(' ').next()?.parse().ok()
        })
        .expect("the simulated Pioneer's packet counts in the agent log");
    assert!(bad_checksums > 0, "no packet arrived damaged");
    let agent = "robot-agent";
    assert!(
        run.counter(agent, "control_steps") > 0,
        "no agent telemetry seen: {:?}",
        run.counters
    );
    assert_eq!(
        run.counter(agent, "link_losses"),
        0,
        "the agent lost its serial link: {:?}",
        run.counters.get(agent)
    );
    eprintln!(
        "serial noise: {bad_checksums} damaged packets at the robot, {} lone contact statuses ignored, {} safety stops",
        run.counter(agent, "contacts_unconfirmed"),
        run.counter(agent, "safety_stops")
    );
    assert_ends_behind_the_stopped_target("serial noise", &run.report);
}
