//! The live sessions' scratch folders, `wint3r-session-PID-N` in the temp dir: one per session,
//! removed when the session ends. A server that is killed cannot remove its own, so a server
//! starting removes those of servers whose process is gone.

use std::path::{Path, PathBuf};

const PREFIX: &str = "wint3r-session-";

/// Session `id`'s scratch folder of this process, under `temp`.
pub fn session_dir(temp: &Path, id: u64) -> PathBuf {
    temp.join(format!("{PREFIX}{}-{id}", std::process::id()))
}

/// Removes the scratch folders under `temp` whose server process no longer runs; returns how
/// many. Only where `/proc` tells which processes run: elsewhere nothing is removed. A PID
/// reused by another process keeps its folders until that one is gone too.
pub fn sweep_dead(temp: &Path) -> usize {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return 0;
    }
    let Ok(entries) = std::fs::read_dir(temp) else {
        return 0;
    };
    entries
        .flatten()
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .filter_map(|e| {
            let pid = owner_pid(e.file_name().to_str()?)?;
            (!proc.join(pid.to_string()).exists()).then(|| e.path())
        })
        .filter(|dir| std::fs::remove_dir_all(dir).is_ok())
        .count()
}

/// The PID in a scratch folder's name `wint3r-session-PID-N`.
fn owner_pid(name: &str) -> Option<u32> {
    let (pid, n) = name.strip_prefix(PREFIX)?.split_once('-')?;
    n.parse::<u64>().ok()?;
    pid.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_folders_of_gone_servers_are_removed_and_no_other() {
        let temp = tempfile::tempdir().unwrap();
        let mine = session_dir(temp.path(), 3);
        // No process has PID 2^31 - 1 (pid_max is at most 2^22 on Linux).
        let gone = temp.path().join(format!("{PREFIX}2147483647-0"));
        let gone_file = temp.path().join(format!("{PREFIX}2147483646-1"));
        let other = temp.path().join("wint3r-session-x-1");
        let unrelated = temp.path().join("something-else-2147483647-0");
        for d in [&mine, &gone, &other, &unrelated] {
            std::fs::create_dir(d).unwrap();
        }
        std::fs::write(gone.join("spill"), b"frames").unwrap();
        std::fs::write(&gone_file, b"not a folder").unwrap();
        assert_eq!(sweep_dead(temp.path()), 1);
        assert!(!gone.exists());
        for kept in [&mine, &other, &unrelated, &gone_file] {
            assert!(kept.exists(), "{} was removed", kept.display());
        }
        assert_eq!(sweep_dead(temp.path()), 0);
    }

    #[test]
    fn a_name_is_read_only_in_its_own_form() {
        assert_eq!(owner_pid("wint3r-session-42-7"), Some(42));
        assert_eq!(owner_pid("wint3r-session-42"), None);
        assert_eq!(owner_pid("wint3r-session-42-x"), None);
        assert_eq!(owner_pid("wint3r-session--7"), None);
        assert_eq!(owner_pid("wint3r-job-42-7"), None);
    }
}
