//! Running a plan's stages on several workers: each claims the next stage whose
//! prerequisites are done, by priority.
/// Where a stage of a run stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum StageState {
    Waiting,
    Running,
    Done,
    Failed,
}

/// Claims the next stage whose prerequisites are done (the lowest `priority`, then plan
/// order), waiting while only running stages could unblock one. None once every stage is
/// claimed, or a stage failed (the others then stop at their next claim).
pub(crate) fn next_stage(
    board: &std::sync::Mutex<Vec<StageState>>,
    changed: &std::sync::Condvar,
    needs: &[Vec<usize>],
    priority: impl Fn(usize) -> u8,
) -> Option<usize> {
    let mut b = board.lock().unwrap_or_else(|e| e.into_inner());
    loop {
        if b.contains(&StageState::Failed) {
            return None;
        }
        let ready = (0..b.len())
            .filter(|&i| b[i] == StageState::Waiting && needs[i].iter().all(|&n| b[n] == StageState::Done))
            .min_by_key(|&i| (priority(i), i));
        if let Some(i) = ready {
            b[i] = StageState::Running;
            return Some(i);
        }
        if !b.contains(&StageState::Waiting) || !b.contains(&StageState::Running) {
            return None;
        }
        b = changed.wait(b).unwrap_or_else(|e| e.into_inner());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_is_claimed_only_once_its_prerequisites_are_done_and_by_priority() {
        // 0 <- {1, 2} <- 3; stage 2 goes before 1.
        let needs = vec![vec![], vec![0], vec![0], vec![1, 2]];
        let priority = |i: usize| if i == 2 { 0 } else { 1 };
        let board = std::sync::Mutex::new(vec![StageState::Waiting; 4]);
        let changed = std::sync::Condvar::new();
        let claim = || next_stage(&board, &changed, &needs, priority);
        let finish = |i: usize| board.lock().unwrap()[i] = StageState::Done;
        assert_eq!(claim(), Some(0));
        finish(0);
        assert_eq!(claim(), Some(2));
        assert_eq!(claim(), Some(1));
        finish(2);
        // Stage 3 still waits for 1: a second worker would block, so finish 1 from a thread.
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(std::time::Duration::from_millis(50));
                finish(1);
                changed.notify_all();
            });
            assert_eq!(claim(), Some(3));
        });
        assert_eq!(claim(), None, "nothing left to claim");
    }

    #[test]
    fn a_failed_stage_stops_every_worker_at_its_next_claim() {
        let needs = vec![vec![], vec![]];
        let board = std::sync::Mutex::new(vec![StageState::Failed, StageState::Waiting]);
        let changed = std::sync::Condvar::new();
        assert_eq!(next_stage(&board, &changed, &needs, |_| 0), None);
    }
}
