#!/usr/bin/env bash
# The terminal workbench end to end in a real terminal (tmux, 80x24): keys record and keep a
# teleop demo, mark the handle, start, pause, resume and stop a tiny training, fit the demo's
# skill and fill the Transfer table, the screens show what they should, a resize redraws, q
# and Ctrl-C each end the process with the terminal restored (cooked mode, echo on). Fails on
# the first screen that lacks its text, printing that screen.
#   scripts/tui-e2e.sh [KISGMM_BINARY] [CAPTURES_DIR]
# With CAPTURES_DIR, each screen's text goes to CAPTURES_DIR/<screen>.txt (docs/tui.md shows them).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin="${1:-target/debug/kisgmm}"
captures="${2:-}"
if ! command -v tmux >/dev/null; then
  echo "installing tmux (Debian's)" >&2
  DEBIAN_FRONTEND=noninteractive apt-get install -y -q tmux >&2
fi
[ -x "$bin" ] || { echo "tui-e2e: no binary at $bin (cargo build -p kisgmm-app)" >&2; exit 1; }
ws=$(mktemp -d)
session="kisgmm-e2e-$$"
cleanup() { tmux kill-session -t "$session" 2>/dev/null || true; rm -rf "$ws"; }
trap cleanup EXIT

fail() { echo "tui-e2e: $*" >&2; tmux capture-pane -p -t "$session" >&2 || true; exit 1; }
screen() { tmux capture-pane -p -t "$session"; }
# Waits up to $2 seconds (default 20) for the pane to show $1.
wait_for() {
  local want="$1" secs="${2:-20}" i
  for ((i = 0; i < secs * 10; i++)); do
    if screen | grep -qF -- "$want"; then return 0; fi
    sleep 0.1
  done
  fail "the screen never showed: $want"
}
keys() { tmux send-keys -t "$session" "$@"; sleep 0.3; }
capture() { [ -n "$captures" ] && { mkdir -p "$captures"; screen > "$captures/$1.txt"; } || true; }

# A shell in the pane, so that what the workbench leaves of the terminal can be read after it.
tmux new-session -d -s "$session" -x 80 -y 24 "env PS1='e2e\$ ' bash --norc --noprofile"
sleep 0.3
keys "$bin tui --workspace $ws" Enter
wait_for "F1 Jobs"
wait_for "no jobs yet"
capture dashboard-empty

keys F2
wait_for "wrist camera"
wait_for "not recording"
keys r
for _ in 1 2 3 4 5 6; do keys c; done
wait_for "REC 19 steps"
keys r
wait_for "k keep"
keys k
wait_for "kept "
[ -f "$ws/datasets/teleop-drawer-A/demo_0000.npz" ] || fail "the kept demo is not in the dataset"
capture teleop

keys F3
wait_for "cursor pixel"
keys S-Right
wait_for "cursor pixel (47,"
keys Enter
wait_for "mm from the ground truth"
capture keypoint

keys F6
wait_for "teleop-drawer-A (1 demos)"
keys v
wait_for "valid: 1 demos"
capture datasets

keys F4
wait_for "configs"
wait_for "tiny: yes"
keys s
keys F1
wait_for "jobs (1)"
wait_for "train kis-gmm" 30
wait_for "success by evaluation" 30
wait_for "episode 0: success" 180
capture dashboard
keys F4
wait_for "running:" 30
capture train
keys p
keys F1
wait_for "paused"
# Resumed and stopped from the Train screen in one go: the tiny job's 20 episodes take 2 s on
# a fast instance, and going to the dashboard for "resumed" between the keys let it finish
# before the stop came. Both lines are then in the dashboard's log.
keys F4
keys u
keys x
keys F1
wait_for "cancelled" 60
screen | grep -qF "resumed" || fail "the screen never showed: resumed"

keys F5
wait_for "results"
keys 1
wait_for "desk easy"
keys -
wait_for "trials: 5"
# Enter fits the teleop dataset's skill first, then plays it.
keys Enter
for ((i = 0; i < 600; i++)); do
  [ -f "$ws/skills/teleop-drawer-A.json" ] && break
  sleep 0.1
done
[ -f "$ws/skills/teleop-drawer-A.json" ] || fail "the teleop dataset's skill was never fitted"
sleep 1
keys Enter
wait_for "GMM at the truth"
# The row itself says finished (the status line's notices may say so of the fit job).
for ((i = 0; i < 1800; i++)); do
  screen | grep -F "GMM at the truth" | grep -qF finished && break
  sleep 0.1
done
screen | grep -F "GMM at the truth" | grep -qF finished || fail "the evaluation's row never said finished"
capture transfer

# A bigger terminal: the layout grows with it.
tmux resize-window -t "$session" -x 120 -y 32
sleep 0.5
screen | awk 'length > 100 { found = 1 } END { exit !found }' || fail "no line wider than 100 columns after the resize"

# Ends with the shell's prompt back and the terminal as the shell left it.
restored() {
  local i
  for ((i = 0; i < 50; i++)); do
    pgrep -f -- "tui --workspace $ws" >/dev/null || break
    sleep 0.1
  done
  pgrep -f -- "tui --workspace $ws" >/dev/null && fail "$1 did not end the workbench"
  wait_for "e2e\$" 10
  tmux send-keys -t "$session" clear Enter
  sleep 0.3
  keys "stty -a | tr ' ;' '\n\n' | grep -xE -- '-?(icanon|echo)' | tr '\n' ' '; echo" Enter
  sleep 0.5
  screen | grep -q -- "^icanon echo" || fail "the terminal was left in raw mode after $1"
}
keys q
restored q
tmux resize-window -t "$session" -x 80 -y 24
keys "$bin tui --workspace $ws" Enter
wait_for "F1 Jobs"
keys C-c
restored Ctrl-C
echo "tui-e2e: every screen showed what it should"
