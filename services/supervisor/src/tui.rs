//! `mbfc supervisor --tui`: a live dashboard.

use crate::View;
use crate::core::SupervisorCore;
use mbfc_protocol::{ModeRequest, ServoMode, SystemState};
use ratatui::DefaultTerminal;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Direction, Layout};
use ratatui::style::{Color, Style, Stylize};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph, Sparkline};
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Key {
    Enable,
    Disable,
    SafeStop,
    Reset,
    Quit,
}

impl Key {
    pub fn request(self) -> Option<ModeRequest> {
        match self {
            Key::Enable => Some(ModeRequest::Enable),
            Key::Disable => Some(ModeRequest::Disable),
            Key::SafeStop => Some(ModeRequest::SafeStop),
            Key::Reset => Some(ModeRequest::ResetFault),
            Key::Quit => None,
        }
    }
}

pub struct Dashboard {
    terminal: DefaultTerminal,
}

impl Dashboard {
    pub fn start() -> std::io::Result<Self> {
        Ok(Dashboard {
            terminal: ratatui::try_init()?,
        })
    }

    /// Draw once and return a key if one was pressed.
    pub fn draw(&mut self, core: &SupervisorCore, view: &View) -> std::io::Result<Option<Key>> {
        self.terminal.draw(|f| {
            let rows = Layout::default()
                .direction(Direction::Vertical)
                .constraints([
                    Constraint::Length(5),
                    Constraint::Length(5),
                    Constraint::Length(5),
                    Constraint::Length(5),
                    Constraint::Min(1),
                ])
                .split(f.area());
            let state_color = match core.state() {
                SystemState::Enabled => Color::Green,
                SystemState::Standby | SystemState::Init => Color::Yellow,
                SystemState::Fault | SystemState::SafeStop => Color::Red,
            };
            let st = core.last_state();
            let mode = st.and_then(|s| ServoMode::from_u8(s.mode)).map_or("—", |m| m.name());
            let controller = st
                .and_then(|s| mbfc_config::ControllerKind::from_code(s.controller))
                .map_or("—", |k| k.name());
            let up = |b: bool| if b { "up".green() } else { "LOST".red().bold() };
            let master = if core.master_alive() {
                "up".green()
            } else if core.master_seen() {
                "LOST".red().bold()
            } else {
                "not seen".yellow()
            };
            let head = vec![
                Line::from(vec![
                    "state ".into(),
                    core.state().name().fg(state_color).bold(),
                    format!("  ({})", core.reason()).into(),
                ]),
                Line::from(format!("servo mode {mode}   controller {controller}")),
                Line::from(vec![
                    "servo ".into(),
                    up(core.servo_alive()),
                    "   master ".into(),
                    master,
                    "   logger ".into(),
                    if core.logger_alive() { "up".green() } else { "down".yellow() },
                ]),
            ];
            f.render_widget(Paragraph::new(head).block(Block::default().borders(Borders::ALL).title(" mbfc supervisor ")), rows[0]);
            // Sparklines take unsigned bars: draw each signal above its own minimum.
            let spark = |data: &[f64], title: String, color: Color| {
                let lo = data.iter().copied().filter(|v| v.is_finite()).fold(f64::INFINITY, f64::min);
                let scaled: Vec<u64> = data
                    .iter()
                    .map(|v| if v.is_finite() { ((v - lo) * 100.0) as u64 } else { 0 })
                    .collect();
                (scaled, title, color)
            };
            let width = rows[1].width.saturating_sub(2) as usize;
            let tail = |v: &[f64]| v[v.len().saturating_sub(width)..].to_vec();
            for (i, (data, name, color)) in [(tail(&view.fd), "Fd", Color::Blue), (tail(&view.fe), "Fe", Color::Red)]
                .into_iter()
                .enumerate()
            {
                let last = data.last().copied().unwrap_or(f64::NAN);
                let (scaled, title, color) = spark(&data, format!(" {name} into the wall {last:.2} N "), color);
                f.render_widget(
                    Sparkline::default()
                        .block(Block::default().borders(Borders::ALL).title(title))
                        .data(&scaled)
                        .style(Style::default().fg(color)),
                    rows[1 + i],
                );
            }
            let timing = view.timing.map_or("no TimingReport yet".to_string(), |t| {
                format!(
                    "lateness p50 {:.0} µs  p99 {:.0} µs  p99.9 {:.0} µs  max {:.0} µs   skipped periods {}   overruns {}",
                    t.lateness.p50 as f64 / 1e3,
                    t.lateness.p99 as f64 / 1e3,
                    t.lateness.p999 as f64 / 1e3,
                    t.lateness.max as f64 / 1e3,
                    t.skipped_periods,
                    t.overruns
                )
            });
            let mut lines = vec![
                Line::from(timing),
                Line::from(format!("passivity observer energy {:+.4} J", core.passivity_energy())),
            ];
            if let Some(l) = &view.link {
                lines.push(Line::from(l.describe()));
            }
            f.render_widget(Paragraph::new(lines).block(Block::default().borders(Borders::ALL).title(" timing ")), rows[3]);
            f.render_widget(Paragraph::new("e enable   d disable   s safe stop   r reset   q / Ctrl-C quit"), rows[4]);
        })?;
        if event::poll(Duration::from_millis(0))?
            && let Event::Key(k) = event::read()?
            && k.kind == KeyEventKind::Press
        {
            // In raw mode Ctrl-C is a key, not SIGINT: it quits like q.
            if k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL) {
                return Ok(Some(Key::Quit));
            }
            return Ok(match k.code {
                KeyCode::Char('e') => Some(Key::Enable),
                KeyCode::Char('d') => Some(Key::Disable),
                KeyCode::Char('s') => Some(Key::SafeStop),
                KeyCode::Char('r') => Some(Key::Reset),
                KeyCode::Char('q') | KeyCode::Esc => Some(Key::Quit),
                _ => None,
            });
        }
        Ok(None)
    }
}

impl Drop for Dashboard {
    fn drop(&mut self) {
        ratatui::restore();
    }
}
