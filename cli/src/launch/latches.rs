//! What the supervisor's latch store holds, as the launcher and `qolo clean` tell a person.

use qolo_safety::store::Record;

/// What an earlier run left in the latch store, if it holds anything.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Kept {
    /// A record with latches or an engaged end.
    Record(Record),
    /// A store the supervisor cannot read (it then withholds motion): why.
    Unreadable(String),
}

/// The latch store of `instance`, if it holds anything a supervisor would act on.
pub fn kept(instance: &str) -> Option<Kept> {
    let path = qolo_mesh::latch_file(instance);
    match qolo_mesh::read_private(&path) {
        Ok(None) => None,
        Ok(Some(text)) => match Record::parse(&text) {
            Ok(r) if r.latched == 0 && !r.engaged => None,
            Ok(r) => Some(Kept::Record(r)),
            Err(e) => Some(Kept::Unreadable(e.to_string())),
        },
        Err(e) => Some(Kept::Unreadable(e.to_string())),
    }
}

impl Kept {
    /// The names of what is kept, as the supervisor will report it.
    pub fn names(&self) -> Vec<&'static str> {
        match self {
            Kept::Record(r) => {
                let mut n: Vec<&str> = qolo_safety::fault_names(r.latched).collect();
                if r.engaged && !n.contains(&"supervisor_lost_engaged") {
                    n.push("supervisor_lost_engaged");
                }
                n
            }
            Kept::Unreadable(_) => vec!["supervisor_lost_engaged", "latch_not_kept"],
        }
    }

    /// One phrase for a person.
    pub fn describe(&self) -> String {
        match self {
            Kept::Record(r) => format!(
                "latched faults [{}]{}",
                self.names().join(", "),
                if r.engaged {
                    " (the supervisor ended engaged)"
                } else {
                    ""
                }
            ),
            Kept::Unreadable(why) => format!("an unreadable latch store ({why})"),
        }
    }
}

/// Removes the latch store when it holds nothing (no latch, not engaged), and the instance's
/// private folder with it if nothing else is there: a run that ended cleanly leaves nothing.
pub fn forget_if_empty(instance: &str) {
    let path = qolo_mesh::latch_file(instance);
    let empty = matches!(
        qolo_mesh::read_private(&path),
        Ok(Some(text)) if Record::parse(&text).is_ok_and(|r| r.latched == 0 && !r.engaged)
    );
    if empty {
        let _ = std::fs::remove_file(&path);
    }
    let _ = std::fs::remove_dir(qolo_mesh::instance_dir(instance));
}
