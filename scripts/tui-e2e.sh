#!/usr/bin/env bash
# The terminal workbench end to end in a real terminal (tmux, 80x24): keys record and keep a
# teleop demo, mark the handle, start and stop a tiny training, the screens show what they
# should, a resize redraws, q restores the terminal and ends the process. Fails on the first
# screen that lacks its text, printing that screen.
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

tmux new-session -d -s "$session" -x 80 -y 24 "$bin tui --workspace $ws"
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
keys x
wait_for "cancelled" 60

keys F5
wait_for "results"
keys 1
wait_for "desk easy"
capture transfer

# A bigger terminal: the layout grows with it.
tmux resize-window -t "$session" -x 120 -y 32
sleep 0.5
screen | awk 'length > 100 { found = 1 } END { exit !found }' || fail "no line wider than 100 columns after the resize"

keys q
for ((i = 0; i < 50; i++)); do
  tmux has-session -t "$session" 2>/dev/null || break
  sleep 0.1
done
if tmux has-session -t "$session" 2>/dev/null; then fail "q did not end the workbench"; fi
echo "tui-e2e: every screen showed what it should"
