//! Leftovers of killed canopy processes (issue 12 item 2): temporary files and scratch folders
//! are named with the host and pid of the process that made them (`<host>-<pid>-<n>` at the end
//! of the name), so that a later run on the same host can tell a killed writer's leftovers
//! (that pid is no longer alive) from those of a live one (another shard, another stage) and
//! remove only the former. Names from another host are never touched: its pids mean nothing
//! here.

use std::sync::OnceLock;

/// This host's name as it appears in file names: `/proc/sys/kernel/hostname` (or `$HOSTNAME`),
/// with anything but ASCII letters, digits, `.`, `-` and `_` replaced by `_`.
pub fn host() -> &'static str {
    static HOST: OnceLock<String> = OnceLock::new();
    HOST.get_or_init(|| {
        let raw = std::fs::read_to_string("/proc/sys/kernel/hostname")
            .ok()
            .or_else(|| std::env::var("HOSTNAME").ok())
            .unwrap_or_default();
        let name: String = raw
            .trim()
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | '_') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        // Without a name, `localhost` (leftovers are then matched by pid on any unnamed host).
        if name.is_empty() {
            "localhost".into()
        } else {
            name
        }
    })
}

/// `<host>-<pid>` of this process: put it, then `-<n>`, at the end of a leftover's name.
pub fn owner_tag() -> String {
    format!("{}-{}", host(), std::process::id())
}

/// Whether a process with this pid is running (or a zombie) on this host. Where that cannot
/// be told (no `/proc`), every process counts as alive and nothing is cleaned.
fn alive(pid: u32) -> bool {
    if cfg!(target_os = "linux") {
        std::path::Path::new(&format!("/proc/{pid}")).exists()
    } else {
        true
    }
}

/// For a name ending in `<host>-<pid>-<n>` made by a process of this host that is gone: the
/// part of the name before the host. `None` for other names, other hosts and live processes.
pub fn stale_prefix(name: &str) -> Option<&str> {
    let mut it = name.rsplitn(3, '-');
    let (n, pid, rest) = (it.next()?, it.next()?, it.next()?);
    if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let pid: u32 = pid.parse().ok()?;
    let before = rest.strip_suffix(host())?;
    (pid != std::process::id() && !alive(pid)).then_some(before)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_dead_processes_of_this_host_are_stale() {
        let h = host();
        // Reaped: its pid is free (until reused, which a test run does not wait for).
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let mine = std::process::id();
        assert_eq!(
            stale_prefix(&format!(".a.parquet.{h}-{dead}-3")),
            Some(".a.parquet.")
        );
        assert_eq!(
            stale_prefix(&format!("canopy-bag-{h}-{dead}-0")),
            Some("canopy-bag-")
        );
        assert_eq!(stale_prefix(&format!(".a.parquet.{h}-{mine}-3")), None);
        assert_eq!(stale_prefix(&format!(".a.parquet.{h}x-{dead}-3")), None);
        assert_eq!(stale_prefix(&format!(".a.parquet.{h}-{dead}-x")), None);
        assert_eq!(stale_prefix(&format!(".a.parquet.{dead}-3")), None);
        assert_eq!(owner_tag(), format!("{h}-{mine}"));
    }
}
