//! One fixed example of every message, shared by the golden-vector and the
//! property tests.

use protocol::*;

pub fn state() -> StateSample {
    StateSample {
        crane_id: 12,
        seq: 4500,
        sample_time_ns: 45_000_000_000,
        publish_unix_ns: 1_796_000_000_123_456_789,
        twist_angle_rad: 2.5f64.to_radians(),
        twist_rate_rad_s: -0.0125,
        rope_length_m: 20.0,
        skew_position_1_m: 0.125,
        skew_position_2_m: -0.125,
        status: StatusBits::SIMULATED | StatusBits::LOCKSTEP,
    }
}

pub fn command() -> ActuatorCommand {
    ActuatorCommand {
        crane_id: 12,
        seq: 4499,
        answers_state_seq: 4500,
        state_receive_unix_ns: 1_796_000_000_123_500_000,
        publish_unix_ns: 1_796_000_000_123_520_000,
        skew_displacement_m: -0.25,
        mode: CommandMode::Track,
    }
}

pub fn controller_telemetry() -> ControllerTelemetry {
    ControllerTelemetry {
        crane_id: 12,
        seq: 45,
        answers_state_seq: 4500,
        sample_time_ns: 45_000_000_000,
        publish_unix_ns: 1_796_000_000_200_000_000,
        law: LawKind::Irl,
        feedback_gain_f: [3.5, 4.25],
        feedforward_gain_g: 1.0,
        lyapunov_p: [2.0, 0.5, 1.5],
        irl_updates_accepted: 7,
        irl_updates_rejected: 2,
        irl_last_outcome: IrlOutcome::IllConditioned,
        saturated: false,
        step_time_ns: 180,
        residence_ns: 21_000,
    }
}

pub fn loop_telemetry() -> LoopTelemetry {
    LoopTelemetry {
        crane_id: 12,
        seq: 3,
        publish_unix_ns: 1_796_000_001_000_000_000,
        first_state_seq: 300,
        samples: 100,
        round_trip: Percentiles {
            min_ns: 55_000,
            p50_ns: 68_000,
            p99_ns: 120_000,
            p999_ns: 400_000,
            max_ns: 1_300_000,
        },
        controller_residence: Percentiles {
            min_ns: 9_000,
            p50_ns: 12_000,
            p99_ns: 30_000,
            p999_ns: 80_000,
            max_ns: 150_000,
        },
        missed_deadlines: 1,
        commands_rejected: 0,
        commands_malformed: 2,
    }
}

pub fn health() -> HealthEvent {
    HealthEvent {
        crane_id: 12,
        seq: 9,
        time_unix_ns: 1_796_000_002_000_000_000,
        node: NodeRef {
            role: Role::Drive,
            canopen_node_id: Some(2),
        },
        state: NodeState::SafeStop,
        fault: Some(Fault {
            code: FaultCode::Emergency {
                error_code: 0x2310,
                error_register: 0x03,
            },
            latched: true,
            active: true,
        }),
        version: "0.1.0".into(),
        config_hash: 0x0123_4567_89ab_cdef,
    }
}

pub fn operator() -> OperatorCommand {
    OperatorCommand {
        crane_id: 12,
        seq: 1,
        time_unix_ns: 1_796_000_003_000_000_000,
        operator: "op1".into(),
        action: OperatorAction::AcknowledgeFault,
        signature: None,
    }
}

/// [`operator`] signed by the key whose seed is 32 bytes of 7 (ed25519 is
/// deterministic: the vector pins the signed bytes and the scheme).
pub fn signed_operator() -> OperatorCommand {
    let mut cmd = operator();
    protocol::operator_auth::OperatorKey::from_seed("op1", [7; 32])
        .unwrap()
        .sign(&mut cmd);
    cmd
}

/// An operator's confirmation that the twist encoder (node 5) was
/// checked, signed by the same key as [`signed_operator`] (wire version 4:
/// an action that carries a node id).
pub fn confirm_sensor() -> OperatorCommand {
    let mut cmd = OperatorCommand {
        seq: 2,
        action: OperatorAction::ConfirmSensor { node_id: 5 },
        ..operator()
    };
    protocol::operator_auth::OperatorKey::from_seed("op1", [7; 32])
        .unwrap()
        .sign(&mut cmd);
    cmd
}

/// A drive's lost position, as the gateway reports it (wire version 4: a
/// fault that carries counts).
pub fn position_lost() -> HealthEvent {
    HealthEvent {
        fault: Some(Fault {
            code: FaultCode::PositionLost {
                before_counts: 50_000,
                after_counts: 0,
            },
            latched: true,
            active: true,
        }),
        ..health()
    }
}

/// An operator's twist test, signed (wire version 5: an action that
/// carries a test).
pub fn start_test() -> OperatorCommand {
    use protocol::twist_test::{AfterExcitation, TestSignal, TwistTest};
    let mut cmd = OperatorCommand {
        seq: 3,
        action: OperatorAction::StartTest {
            test: TwistTest {
                signal: TestSignal::Prbs {
                    hold_ms: 600,
                    seed: 0xACE1,
                },
                amplitude_mm: 10,
                rate_mm_s: 50,
                excite_ms: 50_000,
                observe_ms: 10_000,
                twist_bound_mdeg: 2_000,
                after: AfterExcitation::FreeDecay,
            },
        },
        ..operator()
    };
    protocol::operator_auth::OperatorKey::from_seed("op1", [7; 32])
        .unwrap()
        .sign(&mut cmd);
    cmd
}

/// A twist test aborted, as the gateway reports it (wire version 5).
pub fn test_aborted() -> HealthEvent {
    HealthEvent {
        fault: Some(Fault {
            code: FaultCode::TestAborted,
            latched: true,
            active: true,
        }),
        ..health()
    }
}

/// Every example, encoded, with its name.
pub fn all_encoded() -> Vec<(&'static str, Vec<u8>)> {
    vec![
        ("state", encode(&state())),
        ("command", encode(&command())),
        ("controller_telemetry", encode(&controller_telemetry())),
        ("loop_telemetry", encode(&loop_telemetry())),
        ("health", encode(&health())),
        ("operator", encode(&operator())),
        ("signed_operator", encode(&signed_operator())),
        ("confirm_sensor", encode(&confirm_sensor())),
        ("position_lost", encode(&position_lost())),
        ("start_test", encode(&start_test())),
        ("test_aborted", encode(&test_aborted())),
    ]
}
