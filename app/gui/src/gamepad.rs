//! Gamepad teleop over gilrs: the first connected pad drives the hand alongside the keyboard.
//!
//! Left stick: x and y; right stick: up and down (vertical) and the hand's turn about the
//! vertical (horizontal); A (south) toggles the gripper, Y (north) records and stops, X (west)
//! keeps, B (east) discards, Start plays and stops the skill, Select switches the world and hand
//! frames, the d-pad's up and down change the speed. What the pad reads is turned into the
//! same teleop command and hotkeys as the keyboard's, by pure functions the tests check; gilrs
//! itself is only polled here.
use kisgmm_session::TeleopCommand;

/// The radial dead zone of each stick: worn sticks rest up to about 0.1 off centre.
pub const DEADZONE: f64 = 0.15;

/// Where the pad's sticks stand, each axis in [-1, 1] (x right, y up).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PadSticks {
    pub left: [f64; 2],
    pub right: [f64; 2],
}

/// A pad button pressed, as the hotkey it stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PadPress {
    Gripper,
    Record,
    Keep,
    Discard,
    Play,
    Frame,
    Faster,
    Slower,
}

/// What the pad gave this frame: its sticks (None: no pad) and the buttons pressed since.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PadInput {
    pub sticks: Option<PadSticks>,
    pub presses: Vec<PadPress>,
}

impl PadInput {
    pub fn pressed(&self, p: PadPress) -> bool {
        self.presses.contains(&p)
    }

    /// The motion the sticks ask for: a direction in the teleop frame and a turn, each axis in
    /// [-1, 1] of the teleop speed; None inside the dead zones.
    pub fn motion(&self) -> Option<([f64; 3], f64)> {
        let s = self.sticks?;
        let [x, y] = dead_zone(s.left);
        let [turn, z] = dead_zone(s.right);
        // Right stick to the right turns clockwise seen from above: a negative turn.
        let out = ([x, y, z], -turn);
        (out.0.iter().any(|v| *v != 0.0) || out.1 != 0.0).then_some(out)
    }
}

/// A stick's reading with the radial dead zone taken out and the rest rescaled to [0, 1], so
/// a small push moves slowly rather than jumping to the dead zone's edge.
pub fn dead_zone(v: [f64; 2]) -> [f64; 2] {
    let v = v.map(|a| if a.is_finite() { a.clamp(-1.0, 1.0) } else { 0.0 });
    let r = (v[0] * v[0] + v[1] * v[1]).sqrt();
    if r <= DEADZONE {
        return [0.0, 0.0];
    }
    let scale = ((r - DEADZONE) / (1.0 - DEADZONE)).min(1.0) / r;
    [v[0] * scale, v[1] * scale]
}

/// The hotkey a pad button stands for.
pub fn press_for(button: gilrs::Button) -> Option<PadPress> {
    use gilrs::Button;
    Some(match button {
        Button::South => PadPress::Gripper,
        Button::North => PadPress::Record,
        Button::West => PadPress::Keep,
        Button::East => PadPress::Discard,
        Button::Start => PadPress::Play,
        Button::Select => PadPress::Frame,
        Button::DPadUp => PadPress::Faster,
        Button::DPadDown => PadPress::Slower,
        _ => return None,
    })
}

/// The gamepads the window reads: gilrs where it started, else why not.
pub struct Gamepads {
    gilrs: Option<gilrs::Gilrs>,
    /// Why there are no gamepads (gilrs could not start, or the window was opened without).
    unavailable: Option<String>,
}

impl Gamepads {
    /// Starts gilrs; where it cannot (no udev, no input devices folder), the window goes on
    /// with the keyboard and says why.
    pub fn connect() -> Gamepads {
        match gilrs::Gilrs::new() {
            Ok(g) => Gamepads {
                gilrs: Some(g),
                unavailable: None,
            },
            // A platform without gamepad support still hands back a working (empty) context.
            Err(gilrs::Error::NotImplemented(g)) => Gamepads {
                gilrs: Some(g),
                unavailable: None,
            },
            Err(e) => Gamepads {
                gilrs: None,
                unavailable: Some(format!("gamepads unavailable: {e}")),
            },
        }
    }

    /// No gamepads (the headless tests, whose input is scripted).
    pub fn none() -> Gamepads {
        Gamepads {
            gilrs: None,
            unavailable: Some("gamepads off".into()),
        }
    }

    /// What the pad gave since the last call: the presses of any pad, the sticks of the first
    /// connected one.
    pub fn poll(&mut self) -> PadInput {
        let Some(g) = &mut self.gilrs else {
            return PadInput::default();
        };
        let mut presses = Vec::new();
        while let Some(gilrs::Event { event, .. }) = g.next_event() {
            if let gilrs::EventType::ButtonPressed(b, _) = event {
                presses.extend(press_for(b));
            }
        }
        let sticks = g.gamepads().next().map(|(_, pad)| {
            let axis = |a: gilrs::Axis| pad.axis_data(a).map_or(0.0, |d| f64::from(d.value()));
            PadSticks {
                left: [axis(gilrs::Axis::LeftStickX), axis(gilrs::Axis::LeftStickY)],
                right: [axis(gilrs::Axis::RightStickX), axis(gilrs::Axis::RightStickY)],
            }
        });
        PadInput { sticks, presses }
    }

    /// Whether a pad is connected (the window then looks at it every frame).
    pub fn connected(&self) -> bool {
        self.gilrs.as_ref().is_some_and(|g| g.gamepads().next().is_some())
    }

    /// One line for the teleop panel: the pad in use, or why there is none.
    pub fn status(&self) -> String {
        match (&self.gilrs, &self.unavailable) {
            (Some(g), _) => match g.gamepads().next() {
                Some((_, pad)) => format!("gamepad: {}", pad.name()),
                None => "no gamepad connected".into(),
            },
            (None, Some(why)) => why.clone(),
            (None, None) => "no gamepad".into(),
        }
    }
}

/// The pad's motion added to the keyboard's, each axis kept in [-1, 1].
pub fn combined(keys: ([f64; 3], f64), pad: Option<([f64; 3], f64)>) -> ([f64; 3], f64) {
    let (mut d, mut turn) = keys;
    if let Some((pd, pt)) = pad {
        for i in 0..3 {
            d[i] = (d[i] + pd[i]).clamp(-1.0, 1.0);
        }
        turn = (turn + pt).clamp(-1.0, 1.0);
    }
    (d, turn)
}

/// Whether a command moves or turns the hand at all.
pub fn moves(cmd: &TeleopCommand) -> bool {
    cmd.direction.iter().any(|v| *v != 0.0) || cmd.turn != 0.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_resting_stick_inside_the_dead_zone_moves_nothing_and_a_full_push_moves_at_full_speed() {
        assert_eq!(dead_zone([0.1, -0.08]), [0.0, 0.0]);
        let full = dead_zone([1.0, 0.0]);
        assert!((full[0] - 1.0).abs() < 1e-12 && full[1] == 0.0);
        // Just past the edge moves slowly, not at the dead zone's 15%.
        let small = dead_zone([DEADZONE + 0.01, 0.0]);
        assert!(small[0] > 0.0 && small[0] < 0.02, "{small:?}");
        // Diagonals keep their direction; nonsense reads as rest.
        let d = dead_zone([0.6, 0.6]);
        assert!((d[0] - d[1]).abs() < 1e-12);
        assert_eq!(dead_zone([f64::NAN, 0.0]), [0.0, 0.0]);
    }

    #[test]
    fn the_sticks_map_to_x_y_z_and_a_clockwise_turn_to_the_right() {
        let input = |left, right| PadInput {
            sticks: Some(PadSticks { left, right }),
            presses: vec![],
        };
        assert_eq!(input([0.05, 0.0], [0.0, 0.1]).motion(), None);
        let (d, turn) = input([1.0, 0.0], [0.0, 0.0]).motion().unwrap();
        assert!((d[0] - 1.0).abs() < 1e-12 && d[1] == 0.0 && d[2] == 0.0 && turn == 0.0);
        let (d, turn) = input([0.0, 1.0], [0.0, -1.0]).motion().unwrap();
        assert!((d[1] - 1.0).abs() < 1e-12 && (d[2] + 1.0).abs() < 1e-12 && turn == 0.0);
        let (_, turn) = input([0.0, 0.0], [1.0, 0.0]).motion().unwrap();
        assert!((turn + 1.0).abs() < 1e-12, "stick right turns clockwise: {turn}");
        assert_eq!(PadInput::default().motion(), None, "no pad, no motion");
    }

    #[test]
    fn pad_buttons_stand_for_the_keyboards_hotkeys() {
        assert_eq!(press_for(gilrs::Button::South), Some(PadPress::Gripper));
        assert_eq!(press_for(gilrs::Button::North), Some(PadPress::Record));
        assert_eq!(press_for(gilrs::Button::West), Some(PadPress::Keep));
        assert_eq!(press_for(gilrs::Button::East), Some(PadPress::Discard));
        assert_eq!(press_for(gilrs::Button::Start), Some(PadPress::Play));
        assert_eq!(press_for(gilrs::Button::DPadUp), Some(PadPress::Faster));
        assert_eq!(press_for(gilrs::Button::LeftTrigger), None);
    }

    #[test]
    fn keyboard_and_pad_add_up_within_a_full_command() {
        let (d, t) = combined(([1.0, 0.0, 0.0], 1.0), Some(([0.5, 0.5, 0.0], 0.5)));
        assert_eq!(d, [1.0, 0.5, 0.0]);
        assert_eq!(t, 1.0);
        assert_eq!(combined(([0.0, 1.0, 0.0], 0.0), None), ([0.0, 1.0, 0.0], 0.0));
    }

    #[test]
    fn without_gilrs_the_window_says_why_and_reads_no_pad() {
        let mut g = Gamepads::none();
        assert_eq!(g.poll(), PadInput::default());
        assert!(!g.connected());
        assert_eq!(g.status(), "gamepads off");
    }
}
