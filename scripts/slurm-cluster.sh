#!/usr/bin/env bash
# A throw-away one-node Slurm cluster on localhost, for tests and CI.
#
#   bash scripts/slurm-cluster.sh start DIR   # prints `export SLURM_CONF=DIR/slurm.conf` last
#   bash scripts/slurm-cluster.sh stop  DIR
#
# Everything the cluster owns (config, state, spool, logs, pid files) lives in DIR, and the
# ports are picked at random, so several clusters (or a real one) can coexist on one host.
# munged is shared host-wide and is left running by `stop`: other clusters may rely on it.
# Needs root (the daemons run as SlurmUser=root / SlurmdUser=root) and the Debian packages
# slurm-wlm and munge. Written for Slurm 22.05 (Debian bookworm); it works without systemd
# or a usable cgroup tree (containers), which is why the plugins below avoid cgroups.
set -euo pipefail

NODE_NAME=moldynode      # fixed name passed to slurmd -N, so the host name does not matter
CLUSTER_NAME=moldytest
READY_TIMEOUT_S=60       # upper bound on how long `start` waits for the cluster to be usable
STOP_TIMEOUT_S=20        # upper bound on how long `stop` waits for each daemon to exit

die() { echo "slurm-cluster: $*" >&2; exit 1; }
log() { echo "slurm-cluster: $*" >&2; }

usage() { die "usage: $0 {start|stop} DIR"; }

# True when something listens on TCP port $1 (ss is authoritative; /dev/tcp is the fallback
# for hosts without iproute2).
port_in_use() {
    local port=$1
    if command -v ss >/dev/null 2>&1; then
        ss -Htln "sport = :$port" 2>/dev/null | grep -q . && return 0
    fi
    (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && return 0
    return 1
}

# Prints a random free port in 20000-40000 that is not $1 (so the pair never collides).
pick_port() {
    local avoid=${1:-0} port tries
    for tries in $(seq 1 200); do
        port=$(( 20000 + RANDOM % 20001 ))
        [ "$port" != "$avoid" ] || continue
        port_in_use "$port" || { echo "$port"; return 0; }
    done
    die "no free TCP port found in 20000-40000"
}

# kill -0 also succeeds on zombies, and a container's init may reap exited daemons only
# lazily, so a zombie counts as dead here.
proc_alive() {
    local pid=$1 state
    kill -0 "$pid" 2>/dev/null || return 1
    state=$(awk '{ print $3 }' "/proc/$pid/stat" 2>/dev/null) || return 1
    [ "$state" != Z ]
}

# Alive and really the process the pid file names (pid files survive crashes and reboots).
pid_alive() {
    local pidfile=$1 pid
    [ -s "$pidfile" ] || return 1
    pid=$(cat "$pidfile" 2>/dev/null) || return 1
    [[ "$pid" =~ ^[0-9]+$ ]] || return 1
    proc_alive "$pid"
}

# munge authenticates every Slurm RPC; without a working munged nothing else can work.
ensure_munge() {
    if [ ! -s /etc/munge/munge.key ]; then
        log "creating /etc/munge/munge.key"
        install -d -o munge -g munge -m 0700 /etc/munge
        if command -v mungekey >/dev/null 2>&1; then
            mungekey --create --keyfile=/etc/munge/munge.key
        elif command -v create-munge-key >/dev/null 2>&1; then
            create-munge-key -f
        else
            dd if=/dev/urandom of=/etc/munge/munge.key bs=1 count=1024 status=none
        fi
        # munged refuses keys readable by others or not owned by its own user; an existing
        # key is left as it is (the host's munged may already be using it).
        chown munge:munge /etc/munge/munge.key
        chmod 0600 /etc/munge/munge.key
    fi

    if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
        return 0
    fi
    # No pgrep check: an exited munged can linger as a zombie, and munged itself refuses to
    # start when a live daemon already owns the socket, so just try.
    log "munge not answering; starting munged"
    # /run is often a fresh tmpfs in containers, so the socket dir may not exist yet.
    install -d -o munge -g munge -m 0755 /run/munge
    install -d -o munge -g munge -m 0700 /var/log/munge /var/lib/munge
    if id munge >/dev/null 2>&1 && command -v runuser >/dev/null 2>&1; then
        # --force only as a fallback: it also overrides a stale socket left by a killed munged.
        runuser -u munge -- /usr/sbin/munged \
            || runuser -u munge -- /usr/sbin/munged --force \
            || /usr/sbin/munged --force || true
    else
        /usr/sbin/munged --force || true
    fi
    local i
    for i in $(seq 1 50); do      # <= ~10 s
        if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then
            return 0
        fi
        sleep 0.2
    done
    tail -n 20 /var/log/munge/munged.log >&2 2>/dev/null || true
    die "munge does not work (munge -n | unmunge fails)"
}

write_conf() {
    local dir=$1 ctld_port=$2 slurmd_port=$3 cpus mem_mb
    cpus=$(nproc)
    # RealMemory above what slurmd measures would drain the node as "Low RealMemory",
    # so leave some head room below MemTotal.
    mem_mb=$(awk '/^MemTotal:/ { printf "%d", $2 / 1024 * 0.9 }' /proc/meminfo)
    [ "$mem_mb" -ge 1 ] || mem_mb=1

    # Keep it minimal: 22.05 refuses to start on removed options (FastSchedule,
    # ControlMachine, SchedulerPort, ...), so only current ones appear here.
    cat >"$dir/slurm.conf" <<EOF
# Generated by scripts/slurm-cluster.sh; a throw-away test cluster.
ClusterName=$CLUSTER_NAME
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
# The default /bin/mail is absent in slim images and slurmctld logs an error for it.
MailProg=/bin/true

StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info

# No systemd, no writable cgroups in containers: track processes via /proc, no task binding.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SwitchType=switch/none

# One CPU per job by default and per-core allocation, so several 1-CPU jobs run at once.
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
# The default 3 s batch_sched_delay makes each freed CPU sit idle ~3 s before the next
# pending job starts; with 0 a queue of short test jobs drains at ~1 s per wave.
SchedulerParameters=batch_sched_delay=0

# Without an accounting database, scontrol show job is the only record of finished
# jobs; keep them for an hour.
MinJobAge=3600
ReturnToService=2
KillWait=2
OverTimeLimit=0
InactiveLimit=0
MessageTimeout=10
SlurmctldTimeout=30
SlurmdTimeout=60
WaitTime=0

NodeName=$NODE_NAME NodeHostname=localhost NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=debug Nodes=$NODE_NAME Default=YES MaxTime=INFINITE State=UP
EOF
}

# A half-started cluster helps nobody in CI: show why, then take down what did start.
fail_start() {
    local dir=$1; shift
    dump_logs "$dir"
    cmd_stop "$dir" >/dev/null 2>&1 || true
    die "$*"
}

dump_logs() {
    local dir=$1 f
    for f in "$dir/log/slurmctld.log" "$dir/log/slurmd.log"; do
        echo "----- tail $f -----" >&2
        tail -n 40 "$f" >&2 2>/dev/null || echo "(missing)" >&2
    done
}

# Waits for a daemonized process to write its pid file (the daemon writes it after forking).
wait_pidfile() {
    local pidfile=$1 i
    for i in $(seq 1 100); do     # <= ~10 s
        pid_alive "$pidfile" && return 0
        sleep 0.1
    done
    return 1
}

cmd_start() {
    local dir=$1
    mkdir -p "$dir"
    dir=$(cd "$dir" && pwd -P)
    local conf=$dir/slurm.conf

    if pid_alive "$dir/slurmctld.pid" && pid_alive "$dir/slurmd.pid" \
        && SLURM_CONF=$conf timeout 10 scontrol ping >/dev/null 2>&1; then
        log "already running in $dir"
        echo "export SLURM_CONF=$conf"
        return 0
    fi
    # Half a cluster (e.g. a crashed daemon) is not worth repairing: restart both.
    cmd_stop "$dir" >/dev/null

    [ "$(id -u)" = 0 ] || die "must run as root (SlurmUser=root, SlurmdUser=root)"
    command -v slurmctld >/dev/null || die "slurmctld not found (apt-get install slurm-wlm)"
    ensure_munge

    mkdir -p "$dir/state" "$dir/spool" "$dir/log"
    local ctld_port slurmd_port
    ctld_port=$(pick_port)
    slurmd_port=$(pick_port "$ctld_port")
    write_conf "$dir" "$ctld_port" "$slurmd_port"

    # The daemons must not pick up a caller's SLURM_CONF pointing at another cluster.
    export SLURM_CONF=$conf
    local t0=$SECONDS log_off
    # slurmctld appends to its log; only what this start writes counts further down.
    log_off=$(stat -c %s "$dir/log/slurmctld.log" 2>/dev/null || echo 0)
    slurmctld -f "$conf" || fail_start "$dir" "slurmctld failed to start"
    wait_pidfile "$dir/slurmctld.pid" || fail_start "$dir" "slurmctld did not stay up"
    slurmd -f "$conf" -N "$NODE_NAME" || fail_start "$dir" "slurmd failed to start"
    wait_pidfile "$dir/slurmd.pid" || fail_start "$dir" "slurmd did not stay up"

    # Ready means: the controller answers and the node registered as idle (a node that
    # is still "unknown"/"down" would leave the first test jobs pending).
    local i state=""
    for i in $(seq 1 $((READY_TIMEOUT_S * 2))); do
        if (( SECONDS - t0 > READY_TIMEOUT_S )); then break; fi
        if timeout 5 scontrol ping 2>/dev/null | grep -q 'is UP'; then
            state=$(timeout 5 sinfo -h -N -n "$NODE_NAME" -o '%t' 2>/dev/null || true)
            [ "$state" = idle ] && break
        fi
        pid_alive "$dir/slurmctld.pid" && pid_alive "$dir/slurmd.pid" || break
        sleep 0.5
    done
    if [ "$state" != idle ]; then
        timeout 5 sinfo -N -l >&2 2>/dev/null || true
        fail_start "$dir" "cluster in $dir not ready after $((SECONDS - t0)) s (node state: '${state:-?}')"
    fi
    # slurmctld runs its first scheduling pass only ~3 s after it starts; jobs submitted
    # before that just sit PENDING. That pass logs "SchedulerParameters=", so wait for it
    # (bounded, and not fatal: it is only latency, and the message is not an interface).
    for i in $(seq 1 50); do      # <= ~10 s
        tail -c +$((log_off + 1)) "$dir/log/slurmctld.log" 2>/dev/null \
            | grep -q 'SchedulerParameters=' && break
        sleep 0.2
    done
    log "ready in $((SECONDS - t0)) s (ports $ctld_port/$slurmd_port, $dir)"
    echo "export SLURM_CONF=$conf"
}

# SIGTERM then, if it will not go, SIGKILL; bounded either way.
stop_daemon() {
    local pidfile=$1 name=$2 pid i
    pid_alive "$pidfile" || { rm -f "$pidfile"; return 0; }
    pid=$(cat "$pidfile")
    # Only signal what is really a Slurm daemon: a stale pid file may name a reused pid.
    if ! tr '\0' ' ' 2>/dev/null <"/proc/$pid/cmdline" | grep -q "$name"; then
        rm -f "$pidfile"
        return 0
    fi
    kill -TERM "$pid" 2>/dev/null || true
    for i in $(seq 1 $((STOP_TIMEOUT_S * 10))); do
        proc_alive "$pid" || { rm -f "$pidfile"; return 0; }
        sleep 0.1
    done
    log "$name ($pid) ignored SIGTERM for ${STOP_TIMEOUT_S} s; killing it"
    kill -KILL "$pid" 2>/dev/null || true
    for i in $(seq 1 50); do
        proc_alive "$pid" || break
        sleep 0.1
    done
    rm -f "$pidfile"
}

# This cluster's slurmstepds: slurmd starts them with its own environment, which carries
# the SLURM_CONF that cmd_start exported, so the conf path identifies the cluster.
cluster_stepds() {
    local conf=$1 pid
    for pid in $(pgrep -x slurmstepd 2>/dev/null || true); do
        proc_alive "$pid" || continue
        if tr '\0' '\n' 2>/dev/null <"/proc/$pid/environ" | grep -qxF "SLURM_CONF=$conf"; then
            echo "$pid"
        fi
    done
}

# Prints pid $1 and all its descendants, children first.
proc_tree() {
    local child
    for child in $(pgrep -P "$1" 2>/dev/null || true); do
        proc_tree "$child"
    done
    echo "$1"
}

cmd_stop() {
    local dir=$1
    [ -d "$dir" ] || { echo "slurm-cluster: nothing to stop ($dir)"; return 0; }
    dir=$(cd "$dir" && pwd -P)
    local conf=$dir/slurm.conf i pid

    # Jobs outlive slurmd and slurmctld (they run under slurmstepd), so cancel them while
    # the controller can still do it cleanly; otherwise a test's jobs would keep running.
    if pid_alive "$dir/slurmctld.pid" && [ -f "$conf" ]; then
        local jobs
        jobs=$(SLURM_CONF=$conf timeout 10 squeue -h -o %i 2>/dev/null || true)
        if [ -n "$jobs" ]; then
            # shellcheck disable=SC2086  # one word per job id
            SLURM_CONF=$conf timeout 10 scancel $jobs 2>/dev/null || true
            for i in $(seq 1 40); do      # <= ~10 s for the steps to wind down
                [ -z "$(cluster_stepds "$conf")" ] && break
                sleep 0.25
            done
        fi
    fi
    # slurmd first, so the controller does not mark the node down and try to requeue.
    stop_daemon "$dir/slurmd.pid" slurmd
    stop_daemon "$dir/slurmctld.pid" slurmctld
    # Whatever survived (controller already dead, scancel timed out): kill the steps and
    # the job processes under them.
    for pid in $(cluster_stepds "$conf"); do
        # shellcheck disable=SC2046
        kill -KILL $(proc_tree "$pid") 2>/dev/null || true
    done
    echo "slurm-cluster: stopped ($dir)"
}

[ $# -eq 2 ] || usage
case $1 in
    start) cmd_start "$2" ;;
    stop) cmd_stop "$2" ;;
    *) usage ;;
esac
