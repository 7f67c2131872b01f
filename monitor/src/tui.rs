//! `rtg-monitor live`: the terminal view (ratatui). One crane at a time
//! (left/right to switch, q to quit): the twist angle and the command as
//! traces, the controller's gains, P and IRL updates, the loop's latency,
//! faults, who is alive, and each service's version and config hash; the
//! fleet's cranes along the top.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use net::ZenohArgs;
use protocol::CraneId;
use ratatui::layout::{Constraint, Direction, Layout};
use ratatui::style::{Color, Modifier, Style};
use ratatui::symbols;
use ratatui::text::{Line, Span};
use ratatui::widgets::{Axis, Block, Borders, Chart, Dataset, GraphType, Paragraph};
use ratatui::Frame;

use crate::live::{CraneView, LiveModel};

/// Draws the view of `selected` (the first crane if none) into `frame`.
pub fn draw(frame: &mut Frame<'_>, model: &LiveModel, selected: Option<CraneId>) {
    let area = frame.area();
    let rows = Layout::default()
        .direction(Direction::Vertical)
        .constraints([
            Constraint::Length(3),
            Constraint::Min(8),
            Constraint::Min(8),
            Constraint::Length(9),
        ])
        .split(area);
    let crane = selected.or_else(|| model.cranes.keys().next().copied());
    let fleet: Vec<Span<'_>> = model
        .cranes
        .iter()
        .flat_map(|(id, view)| {
            let style = match (Some(*id) == crane, view.faults.is_empty()) {
                (true, _) => Style::default().add_modifier(Modifier::REVERSED),
                (false, false) => Style::default().fg(Color::Red),
                (false, true) => Style::default(),
            };
            [Span::styled(format!(" crane {id} "), style), Span::raw(" ")]
        })
        .collect();
    frame.render_widget(
        Paragraph::new(Line::from(fleet)).block(
            Block::default()
                .borders(Borders::ALL)
                .title("fleet (left/right: crane, q: quit)"),
        ),
        rows[0],
    );
    let Some((id, view)) = crane.and_then(|c| model.cranes.get(&c).map(|v| (c, v))) else {
        frame.render_widget(
            Paragraph::new("no crane seen yet").block(Block::default().borders(Borders::ALL)),
            rows[1],
        );
        return;
    };
    trace(
        frame,
        rows[1],
        &format!("crane {id}: twist angle / deg"),
        &view.twist_deg,
        Color::Cyan,
    );
    trace(
        frame,
        rows[2],
        &format!("crane {id}: skew command u / m"),
        &view.command_m,
        Color::Yellow,
    );
    frame.render_widget(
        Paragraph::new(details(view)).block(Block::default().borders(Borders::ALL).title("state")),
        rows[3],
    );
}

fn trace(
    frame: &mut Frame<'_>,
    area: ratatui::layout::Rect,
    title: &str,
    points: &std::collections::VecDeque<(f64, f64)>,
    color: Color,
) {
    let data: Vec<(f64, f64)> = points.iter().copied().collect();
    let (t0, t1) = match (data.first(), data.last()) {
        (Some(a), Some(b)) if b.0 > a.0 => (a.0, b.0),
        (Some(a), _) => (a.0, a.0 + 1.0),
        _ => (0.0, 1.0),
    };
    let (lo, hi) = data
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else if lo.is_finite() {
        (lo - 1.0, lo + 1.0)
    } else {
        (-1.0, 1.0)
    };
    let chart = Chart::new(vec![Dataset::default()
        .marker(symbols::Marker::Braille)
        .graph_type(GraphType::Line)
        .style(Style::default().fg(color))
        .data(&data)])
    .block(
        Block::default()
            .borders(Borders::ALL)
            .title(title.to_owned()),
    )
    .x_axis(
        Axis::default()
            .bounds([t0, t1])
            .labels([format!("{t0:.1} s"), format!("{t1:.1} s")]),
    )
    .y_axis(
        Axis::default()
            .bounds([lo, hi])
            .labels([format!("{lo:.3}"), format!("{hi:.3}")]),
    );
    frame.render_widget(chart, area);
}

fn details(view: &CraneView) -> Vec<Line<'static>> {
    let mut lines = Vec::new();
    if let Some(s) = &view.last_state {
        lines.push(Line::from(format!(
            "sample {}  twist {:+.3} deg  rate {:+.3} deg/s  rope {:.2} m  trolleys {:+.4} / {:+.4} m",
            s.seq,
            s.twist_angle_rad.to_degrees(),
            s.twist_rate_rad_s.to_degrees(),
            s.rope_length_m,
            s.skew_position_1_m,
            s.skew_position_2_m
        )));
    }
    if let Some(t) = &view.telemetry {
        lines.push(Line::from(format!(
            "law {:?}  F = [{:.3}, {:.3}]  G = {:.3}  P = [{:.3}, {:.3}, {:.3}]  IRL updates {} accepted, {} rejected ({:?})",
            t.law,
            t.feedback_gain_f[0],
            t.feedback_gain_f[1],
            t.feedforward_gain_g,
            t.lyapunov_p[0],
            t.lyapunov_p[1],
            t.lyapunov_p[2],
            t.irl_updates_accepted,
            t.irl_updates_rejected,
            t.irl_last_outcome
        )));
    }
    if let Some(l) = &view.loop_window {
        lines.push(Line::from(format!(
            "loop round trip p50 {:.0} us  p99 {:.0} us  max {:.0} us  missed {}  rejected {}  (window of {} samples)",
            l.round_trip.p50_ns as f64 / 1e3,
            l.round_trip.p99_ns as f64 / 1e3,
            l.round_trip.max_ns as f64 / 1e3,
            l.missed_deadlines,
            l.commands_rejected,
            l.samples
        )));
    }
    let faults = if view.faults.is_empty() {
        "none".to_owned()
    } else {
        view.faults
            .iter()
            .map(|((node, _), code)| format!("{node}: {code:?}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    lines.push(Line::from(vec![
        Span::raw("faults: "),
        Span::styled(
            faults,
            if view.faults.is_empty() {
                Style::default()
            } else {
                Style::default().fg(Color::Red)
            },
        ),
    ]));
    lines.push(Line::from(format!(
        "alive: {}",
        view.alive.iter().cloned().collect::<Vec<_>>().join(", ")
    )));
    for blind in view.blind_spots() {
        lines.push(Line::from(Span::styled(
            format!("cannot see: {blind}"),
            Style::default().fg(Color::Yellow),
        )));
    }
    for (role, s) in &view.services {
        lines.push(Line::from(format!(
            "{role}: {} config {:016x}",
            s.version, s.config_hash
        )));
    }
    lines
}

/// Runs the terminal view until q or Esc (or `stop`).
pub fn run(zenoh: &ZenohArgs, cranes: &[CraneId], stop: &AtomicBool) -> anyhow::Result<()> {
    use ratatui::crossterm::event::{self, Event, KeyCode};
    let session = net::open(zenoh).context("opening the Zenoh session")?;
    let model = Arc::new(Mutex::new(LiveModel::default()));
    let _feed = crate::subscribe::feed_live(&session, cranes, model.clone())?;
    let mut terminal = ratatui::init();
    let mut selected: Option<CraneId> = cranes.first().copied();
    let result = (|| -> anyhow::Result<()> {
        while !stop.load(Ordering::SeqCst) {
            {
                let model = model.lock().unwrap_or_else(|e| e.into_inner());
                terminal.draw(|f| draw(f, &model, selected))?;
            }
            if event::poll(Duration::from_millis(100))? {
                if let Event::Key(key) = event::read()? {
                    let ids: Vec<CraneId> = model
                        .lock()
                        .unwrap_or_else(|e| e.into_inner())
                        .cranes
                        .keys()
                        .copied()
                        .collect();
                    let at = selected.and_then(|s| ids.iter().position(|c| *c == s));
                    match key.code {
                        KeyCode::Char('q') | KeyCode::Esc => break,
                        // Raw mode: Ctrl-C arrives as a key, not a signal.
                        KeyCode::Char('c')
                            if key
                                .modifiers
                                .contains(ratatui::crossterm::event::KeyModifiers::CONTROL) =>
                        {
                            break
                        }
                        KeyCode::Right if !ids.is_empty() => {
                            selected = Some(ids[at.map_or(0, |i| (i + 1) % ids.len())]);
                        }
                        KeyCode::Left if !ids.is_empty() => {
                            selected = Some(ids[at.map_or(0, |i| (i + ids.len() - 1) % ids.len())]);
                        }
                        _ => {}
                    }
                }
            }
        }
        Ok(())
    })();
    ratatui::restore();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    #[test]
    fn the_view_shows_the_crane_its_traces_faults_and_versions() {
        let mut model = LiveModel::default();
        for seq in 0..200u64 {
            let angle = (2.5f64 * (-(seq as f64) / 50.0).exp()).to_radians();
            let state = crate::fixtures::state(41, seq, angle);
            model.on_payload(&protocol::encode(&state));
        }
        let health = protocol::HealthEvent {
            crane_id: 41,
            seq: 0,
            time_unix_ns: 0,
            node: protocol::NodeRef {
                role: protocol::Role::Gateway,
                canopen_node_id: None,
            },
            state: protocol::NodeState::SafeStop,
            fault: Some(protocol::Fault {
                code: protocol::FaultCode::CommandTimeout,
                latched: false,
                active: true,
            }),
            version: "0.1.0+abc".into(),
            config_hash: 0xfeed,
        };
        model.on_payload(&protocol::encode(&health));
        model.on_alive("rtg/41/alive/gateway", true);
        let mut terminal = Terminal::new(TestBackend::new(140, 40)).unwrap();
        terminal.draw(|f| draw(f, &model, None)).unwrap();
        let text: String = terminal
            .backend()
            .buffer()
            .content()
            .iter()
            .map(|c| c.symbol())
            .collect();
        for expected in [
            "crane 41",
            "twist angle / deg",
            "skew command",
            "CommandTimeout",
            "alive: gateway",
            "0.1.0+abc",
            "000000000000feed",
            "sample 199",
        ] {
            assert!(text.contains(expected), "{expected} not in the view");
        }
        // Braille dots: the trace is drawn.
        assert!(text.chars().any(|c| ('\u{2801}'..='\u{28ff}').contains(&c)));
    }
}
