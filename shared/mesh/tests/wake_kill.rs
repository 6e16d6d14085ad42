//! A producer and a consumer killed inside the wake-up path, as real processes with `kill -9`:
//! between the sample's send and the wake, and between a waiter's registration and its sleep.
//! No loop may wait past its fill-in deadline, and nothing may stay wrong for longer than one
//! send. The children are this test binary run again (`QOLO_WAKE_CHILD`).

use qolo_mesh::wake::{WakeWord, SLEEPING};
use qolo_mesh::{now_ns, Mesh};
use qolo_msg::{Intent, Topic};
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

const CHILD: &str = "QOLO_WAKE_CHILD";

/// What a child does, by `QOLO_WAKE_CHILD=<role> <instance>`: says "ready" once its ports are
/// open, waits for a line, steps to where it is to be killed, says "at" and waits for the kill.
#[test]
fn child_entry() {
    let Ok(what) = std::env::var(CHILD) else {
        return;
    };
    let (role, instance) = what.split_once(' ').unwrap();
    let ready = || {
        println!("ready");
        let mut line = String::new();
        std::io::stdin().read_line(&mut line).unwrap();
    };
    let at = || {
        println!("at");
        loop {
            std::thread::sleep(Duration::from_secs(1));
        }
    };
    match role {
        "producer" => {
            let mesh = Mesh::join("wake-producer", instance, &Default::default()).unwrap();
            let mut p = mesh.publisher::<Intent>().unwrap();
            ready();
            // the send without its wake: exactly what a kill between the two leaves
            p.publish_quiet(Intent::default(), now_ns()).unwrap();
            at()
        }
        "waker" => {
            let mesh = Mesh::join("wake-waker", instance, &Default::default()).unwrap();
            let mut p = mesh.publisher::<Intent>().unwrap();
            ready();
            p.publish(Intent::default(), now_ns()).unwrap();
            at()
        }
        "consumer" => {
            let word = WakeWord::open(&qolo_mesh::wake_file(instance, Intent::SERVICE)).unwrap();
            ready();
            word.register();
            // registered, never asleep
            at()
        }
        _ => panic!("no child role {role}"),
    }
}

/// A child with its ports open, waiting for [`Kid::step`].
struct Kid {
    child: Child,
    lines: std::io::Lines<BufReader<std::process::ChildStdout>>,
    role: &'static str,
}

impl Kid {
    fn start(role: &'static str, instance: &str) -> Kid {
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args(["child_entry", "--exact", "--nocapture", "--quiet"])
            .env(CHILD, format!("{role} {instance}"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap();
        let lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let mut kid = Kid { child, lines, role };
        kid.expect("ready");
        kid
    }

    /// Reads the child's lines until `what` (the test harness says its own first).
    fn expect(&mut self, what: &str) {
        for line in self.lines.by_ref() {
            if line.as_deref().is_ok_and(|l| l == what) {
                return;
            }
        }
        let _ = self.child.kill();
        panic!("the {} child ended before saying {what:?}", self.role);
    }

    /// Steps the child to its kill point, then kills it (-9).
    fn step_and_kill(mut self) {
        use std::io::Write;
        let mut stdin = self.child.stdin.take().unwrap();
        stdin.write_all(b"go\n").unwrap();
        stdin.flush().unwrap();
        self.expect("at");
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

/// Steps `kid` to its kill point as soon as a consumer sleeps on the topic, from a thread.
fn step_once_asleep(kid: Kid, instance: &str) -> std::thread::JoinHandle<()> {
    let watch = WakeWord::open(&qolo_mesh::wake_file(instance, Intent::SERVICE)).unwrap();
    std::thread::spawn(move || {
        while watch.load() & SLEEPING == 0 {
            std::thread::yield_now();
        }
        // registered; asleep microseconds later
        std::thread::sleep(std::time::Duration::from_millis(50));
        kid.step_and_kill();
    })
}

#[test]
fn no_loop_waits_past_its_deadline_when_a_producer_or_a_consumer_dies_in_the_wake_up() {
    if std::env::var(CHILD).is_ok() {
        return;
    }
    let instance = format!("wk{}", std::process::id());
    let mesh = Mesh::join("wake-owner", &instance, &Default::default()).unwrap();
    let _owner = mesh.own_services().unwrap();
    let mut sub = mesh.subscriber::<Intent>(4, true).unwrap();
    let word = WakeWord::open(&qolo_mesh::wake_file(&instance, Intent::SERVICE)).unwrap();

    // 1. A producer killed between its send and its wake, five times (a restart storm): the
    // consumer sleeps to its deadline, not past it, and finds the sample there. The stepper
    // sends 50 ms after the consumer registered (it sleeps microseconds later); a send that
    // still came before the sleep (the consumer's second look found it: right, but not this
    // case) is not measured, and the round is done again, up to 15 attempts for 5 rounds.
    let (mut measured, mut attempts) = (0, 0);
    while measured < 5 {
        attempts += 1;
        assert!(
            attempts <= 15,
            "not measured: in {measured} of 15 attempts the producer's send came after the \
             consumer slept"
        );
        let producer = Kid::start("producer", &instance);
        let stepper = step_once_asleep(producer, &instance);
        let deadline = now_ns() + 2_000_000_000;
        let got = sub.wait_until(deadline);
        let woke = now_ns();
        stepper.join().unwrap();
        assert!(got, "the sample the dead producer sent is there");
        assert!(sub.latest().is_some(), "and it reads it");
        if woke < deadline {
            eprintln!("not measured: the send came before the consumer slept; once more");
            continue;
        }
        // a lost wake-up without a deadline would sleep for ever; 5 s late is "for ever"
        assert!(
            woke < deadline + 5_000_000_000,
            "slept {} ms past its fill-in deadline",
            (woke - deadline) / 1_000_000
        );
        measured += 1;
    }

    // 2. A consumer killed between its registration and its sleep, five times: the bit it left
    // makes the next send call the kernel once, and then nothing is left wrong: the next
    // consumer is woken by the next send, long before its deadline.
    // (the topic admits one publisher: each send is a child's, killed after it)
    for round in 0..5 {
        Kid::start("consumer", &instance).step_and_kill();
        assert_eq!(
            word.load() & SLEEPING,
            SLEEPING,
            "the dead consumer's registration"
        );
        Kid::start("waker", &instance).step_and_kill();
        assert_eq!(word.load(), 0, "round {round}: one send cleared it");
        let _ = sub.latest();
        let stepper = step_once_asleep(Kid::start("waker", &instance), &instance);
        let deadline = now_ns() + 30_000_000_000;
        let woken = sub.wait_until(deadline);
        let at = now_ns();
        stepper.join().unwrap();
        assert!(
            woken && at < deadline,
            "round {round}: not woken by the send"
        );
        let _ = sub.latest();
    }
    drop((sub, word, _owner, mesh));
    qolo_mesh::remove_instance_leftovers(&instance);
    qolo_mesh::remove_private(&instance, true);
}
