#!/usr/bin/env bash
# make cluster-smoke: a real SLURM on this one machine, a 4-job sweep through hydra/launcher=slurm, its report.
#
#   1. installs Debian's slurm-wlm and munge when they are missing (apt-get; needs root);
#   2. starts munged, slurmctld and slurmd on a generated slurm.conf (one node = this host, one partition,
#      proctrack/linuxproc and task/none so no cgroup is needed, free ports, a private munge key and socket; key,
#      socket, state, spool, pid files and logs all in a temporary folder), waits until sinfo shows the node idle;
#   3. builds a tiny bank as `make sweep-smoke` does (locally, joblib), then runs
#      `alsl online-run -m method=alsl,no_memory seed=0,1` with hydra/launcher=slurm (4 jobs, 2 s horizon);
#   4. `alsl report sweep=<the sweep folder>`, and checks from its sweep.csv that 4 complete runs were found;
#   5. prints the wall time of every step and writes them to <store>/cluster_smoke.json.
# Every process it starts is stopped by its pid when it ends, on success, failure or Ctrl-C (trap): jobs still in
# the queue are cancelled, then slurmd, slurmctld, any leftover process of this cluster (slurmstepd, a job), munged.
#
# Environment: SMOKE (store.root, default runs/cluster-smoke; emptied first), ALSL (default .venv/bin/alsl),
# NJOBS (bank training processes), PARTITION (default smoke), CPUS (default min(2, nproc)),
# SWEEP_TIMEOUT (seconds before the sweep is interrupted, default 600), KEEP_SLURM=1 keeps the temporary folder.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$REPO"
ALSL=${ALSL:-$REPO/.venv/bin/alsl}
PYTHON=$(dirname "$ALSL")/python
SMOKE=${SMOKE:-runs/cluster-smoke}
NJOBS=${NJOBS:-$(nproc)}
PARTITION=${PARTITION:-smoke}
CPUS=${CPUS:-$(( $(nproc) < 2 ? $(nproc) : 2 ))}
SWEEP_TIMEOUT=${SWEEP_TIMEOUT:-600}
SWEEP=$SMOKE/multirun/sweep-slurm
REPORT=$SMOKE/reports/sweep-slurm
HOST=$(hostname -s)

say() { printf '[cluster-smoke] %s\n' "$*"; }
die() { printf '[cluster-smoke] FAILED: %s\n' "$*" >&2; exit 1; }
now() { date +%s.%N; }
secs() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.1f", b - a }'; }

[[ $(id -u) == 0 ]] || die "needs root (apt-get and the SLURM daemons): sudo make cluster-smoke"
[[ -x $ALSL ]] || die "$ALSL not found: make install"

# ------------------------------------------------------------------------------------------------ the clean-up
W=""               # the temporary folder (slurm.conf, munge key and socket, state, spool, pids, logs)
PIDS=()            # every daemon started, in start order ("name:pid")
POLICY_RC_D=""     # set if this script created /usr/sbin/policy-rc.d for the install
CLEANED=0
STOPPED=0
stop_s=null
T0=$(now)

stop_pid() {  # stop_pid NAME PID: SIGTERM, up to 15 s, then SIGKILL
    local name=$1 pid=$2 i
    kill -0 "$pid" 2>/dev/null || return 0
    kill -TERM "$pid" 2>/dev/null || true
    for i in $(seq 150); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    if kill -0 "$pid" 2>/dev/null; then
        say "$name (pid $pid) ignored SIGTERM: SIGKILL"
        kill -KILL "$pid" 2>/dev/null || true
    fi
    wait "$pid" 2>/dev/null || true
}

session_pids() {  # processes whose environment names this cluster's slurm.conf (slurmstepd, job steps), not us
    local d p
    for d in /proc/[0-9]*; do
        p=${d#/proc/}
        [[ $p == "$$" || $p == "$BASHPID" || " ${PIDS[*]#*:} " == *" $p "* ]] && continue
        grep -qzxF "SLURM_CONF=$W/slurm.conf" "$d/environ" 2>/dev/null && echo "$p"
    done
    return 0
}

stop_cluster() {  # cancel the jobs, stop every daemon and what they left by pid; 1 if anything is still running
    local e pid t0 left=()
    ((${#PIDS[@]})) && ((!STOPPED)) || return 0
    STOPPED=1
    t0=$(now)
    say "stopping the cluster"
    queued=$(squeue -h -o %i 2>&1 | tr '\n' ' ' || true)
    if [[ -n ${queued// /} ]]; then   # jobs left by a failure or Ctrl-C
        say "cancelling the jobs still queued or running: $queued"
        scancel --partition="$PARTITION" || say "scancel failed"
        for _ in $(seq 100); do [[ -z $(squeue -h -o %i 2>/dev/null) ]] && break; sleep 0.1; done
    fi
    for e in "${PIDS[@]}"; do [[ ${e%%:*} == slurmd ]] && stop_pid slurmd "${e#*:}"; done
    for e in "${PIDS[@]}"; do [[ ${e%%:*} == slurmctld ]] && stop_pid slurmctld "${e#*:}"; done
    for pid in $(session_pids); do
        say "left by the cluster: pid $pid ($(tr '\0' ' ' < /proc/"$pid"/cmdline 2>/dev/null | cut -c1-80)): stopping it"
        stop_pid "pid $pid" "$pid"
    done
    for e in "${PIDS[@]}"; do [[ ${e%%:*} == munged ]] && stop_pid munged "${e#*:}"; done
    for e in "${PIDS[@]}"; do kill -0 "${e#*:}" 2>/dev/null && left+=("$e"); done
    left+=($(session_pids))
    stop_s=$(secs "$t0" "$(now)")
    if ((${#left[@]})); then
        say "STILL RUNNING: ${left[*]}"
        return 1
    fi
    say "stopped ${PIDS[*]} in $stop_s s; nothing of this cluster is left running"
}

cleanup() {
    local rc=$? name f
    ((CLEANED)) && return
    CLEANED=1
    trap '' INT TERM   # a second Ctrl-C does not cut the clean-up short
    if [[ -n $POLICY_RC_D ]]; then rm -f "$POLICY_RC_D"; fi
    stop_cluster || rc=1
    if [[ -n $W && -d $W ]]; then
        if ((rc != 0)) && [[ -d $W/log ]]; then
            for name in munged slurmctld slurmd; do   # a daemon's own log, else what it wrote before opening it
                f=$W/log/$name.log; [[ -s $f ]] || f=$W/log/$name.stderr.log
                [[ -s $f ]] && { printf '\n--- last lines of %s\n' "$f" >&2; tail -n 12 "$f" >&2; }
            done
        fi
        mkdir -p "$SMOKE/slurm-logs" && cp "$W"/slurm.conf "$W"/log/*.log "$SMOKE/slurm-logs/" 2>/dev/null || true
        if [[ ${KEEP_SLURM:-0} == 1 ]]; then say "kept $W"; else rm -rf "$W"; fi
    fi
    exit "$rc"
}
trap cleanup EXIT
trap 'say "interrupted"; exit 130' INT
trap 'say "terminated"; exit 143' TERM

# ------------------------------------------------------------------------------------------------ 1. install
t_install0=$(now)
missing=()
for cmd in munged slurmctld slurmd sinfo sbatch; do command -v "$cmd" > /dev/null || missing+=("$cmd"); done
if ((${#missing[@]})); then
    say "installing slurm-wlm and munge (missing: ${missing[*]})"
    if [[ ! -e /usr/sbin/policy-rc.d ]]; then
        # the packages' scripts would start the system's munge/slurm services; this run starts its own
        POLICY_RC_D=/usr/sbin/policy-rc.d
        printf '#!/bin/sh\nexit 101\n' > "$POLICY_RC_D" && chmod 755 "$POLICY_RC_D"
    fi
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends slurm-wlm munge > /dev/null
    if [[ -n $POLICY_RC_D ]]; then rm -f "$POLICY_RC_D"; POLICY_RC_D=""; fi
    install_s=$(secs "$t_install0" "$(now)")
    say "installed $(dpkg-query -W -f '${Package} ${Version}, ' slurm-wlm munge | sed 's/, $//') in $install_s s"
else
    install_s=null
    say "slurm-wlm and munge already installed ($(dpkg-query -W -f '${Package} ${Version}, ' slurm-wlm munge 2>/dev/null | sed 's/, $//'))"
fi

# ------------------------------------------------------------------------------------------------ 2. start SLURM
t_start0=$(now)
W=$(mktemp -d /tmp/alsl-slurm.XXXXXX)
mkdir -p "$W"/{munge,state,spool,run,log}
chmod 755 "$W/munge"   # munged: clients need execute permission on the socket's folder
export SLURM_CONF=$W/slurm.conf
# free TCP ports for slurmctld and slurmd (a system SLURM, if any, keeps 6817/6818)
read -r CTLD_PORT SLURMD_PORT < <("$PYTHON" -c '
import socket
ss = [socket.socket() for _ in range(2)]
for s in ss: s.bind(("127.0.0.1", 0))
print(*(s.getsockname()[1] for s in ss))')
MEM_MB=$(env -u SLURM_CONF slurmd -C 2>/dev/null | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p' | head -n1)
[[ -n $MEM_MB ]] || MEM_MB=$(awk '/^MemTotal/ { print int($2 / 1024) }' /proc/meminfo)

cat > "$SLURM_CONF" <<EOF
# generated by benchmarks/cluster_smoke.sh: a one-node SLURM for the smoke test, everything under $W
ClusterName=alslsmoke
SlurmctldHost=$HOST(127.0.0.1)
SlurmctldPort=$CTLD_PORT
SlurmdPort=$SLURMD_PORT
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$W/munge/munge.socket
CredType=cred/munge
StateSaveLocation=$W/state
SlurmdSpoolDir=$W/spool
SlurmctldPidFile=$W/run/slurmctld.pid
SlurmdPidFile=$W/run/slurmd.pid
SlurmctldLogFile=$W/log/slurmctld.log
SlurmdLogFile=$W/log/slurmd.log
SlurmctldDebug=info
SlurmdDebug=info
# no cgroups (a container): processes tracked by parent pid, no task binding, no accounting daemon
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
MpiDefault=none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU_Memory
ReturnToService=2
MinJobAge=600          # finished jobs stay visible to squeue (and the sacct stand-in) for 10 min
MailProg=/bin/true
KillWait=2             # s from SIGTERM to SIGKILL of a cancelled job (submitit's jobs ignore SIGTERM)
NodeName=$HOST NodeAddr=127.0.0.1 CPUs=$CPUS RealMemory=$MEM_MB State=UNKNOWN
PartitionName=$PARTITION Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF

started() {  # started NAME PID: record a daemon (setsid, in its own session: a Ctrl-C reaches only this script and
             # alsl, so the clean-up still has a controller to cancel jobs with); setsid did not fork, so PID is its pid
    PIDS+=("$1:$2")
    for _ in $(seq 100); do [[ $(cat "/proc/$2/comm" 2>/dev/null) == "$1" ]] && return; sleep 0.05; done
    die "$1 did not start (see $SMOKE/slurm-logs/$1*.log)"
}
head -c 1024 /dev/urandom > "$W/munge/munge.key"
chmod 400 "$W/munge/munge.key"
setsid munged --foreground --force --key-file="$W/munge/munge.key" --socket="$W/munge/munge.socket" \
    --pid-file="$W/run/munged.pid" --seed-file="$W/munge/munged.seed" \
    > /dev/null 2> "$W/log/munged.stderr.log" &
started munged $!
for _ in $(seq 100); do [[ -S $W/munge/munge.socket ]] && break; sleep 0.1; done
[[ -S $W/munge/munge.socket ]] || die "munged did not open its socket"
munge --socket="$W/munge/munge.socket" -n | unmunge --socket="$W/munge/munge.socket" > /dev/null \
    || die "munge cannot encode and decode a credential"

setsid slurmctld -D -f "$SLURM_CONF" > /dev/null 2> "$W/log/slurmctld.stderr.log" &
started slurmctld $!
setsid slurmd -D -f "$SLURM_CONF" -N "$HOST" > /dev/null 2> "$W/log/slurmd.stderr.log" &
started slurmd $!
state=""
for _ in $(seq 600); do   # 60 s
    for e in "${PIDS[@]}"; do kill -0 "${e#*:}" 2>/dev/null || die "${e%%:*} exited"; done
    state=$(sinfo -h -N -n "$HOST" -o %T 2>/dev/null || true)
    [[ $state == idle ]] && break
    sleep 0.1
done
[[ $state == idle ]] || die "node $HOST not idle after 60 s (state: ${state:-none})"
start_s=$(secs "$t_start0" "$(now)")
say "SLURM up in $start_s s: ${PIDS[*]}; partition $PARTITION, node $HOST, $CPUS CPUs, $MEM_MB MB"
sinfo

# ------------------------------------------------------------------------------------------------ 3. bank, sweep
rm -rf "$SMOKE"
mkdir -p "$SMOKE"
t0=$(now)
"$ALSL" offline-train -m 'task=glob(task*)' task.horizon=1.0 task.dt=0.01 offline.samples=4 \
    hydra/launcher=joblib hydra.launcher.n_jobs="$NJOBS" store.root="$SMOKE" progress=false > /dev/null
"$ALSL" build-task-bank store.root="$SMOKE" progress=false
bank_s=$(secs "$t0" "$(now)")
say "bank built locally in $bank_s s"

# submitit polls `sacct` for the jobs' states. sacct needs slurmdbd (a database), which this cluster has not: without
# it submitit warns at every poll and only sees the result files, so a job killed before writing one (time limit,
# out of memory, scancel) would be waited for until SWEEP_TIMEOUT. A stand-in on the sweep's PATH answers submitit's
# one call from slurmctld's memory (squeue --states=all keeps finished jobs for MinJobAge). Used only when the real
# sacct does not work.
SWEEP_PATH=$PATH
if ! sacct -n -X > /dev/null 2>&1; then
    mkdir -p "$W/bin"
    cat > "$W/bin/sacct" <<'SH'
#!/bin/sh
# stand-in for `sacct -o JobID,State,NodeList --parsable2 -j ID ...` (submitit's call) on a cluster without slurmdbd
ids=""
while [ $# -gt 0 ]; do
    case $1 in -j) ids="$ids${ids:+,}$2"; shift 2 ;; *) shift ;; esac
done
echo "JobID|State|NodeList"
exec squeue --noheader --states=all --array ${ids:+--jobs="$ids"} --format='%i|%T|%N'
SH
    chmod 755 "$W/bin/sacct"
    SWEEP_PATH=$W/bin:$PATH
    say "no accounting database (sacct fails): submitit reads job states from squeue through $W/bin/sacct"
fi

say "sweep: 4 jobs through hydra/launcher=slurm"
t0=$(now)
set +e
PATH=$SWEEP_PATH timeout --foreground "$SWEEP_TIMEOUT" "$ALSL" online-run -m method=alsl,no_memory seed=0,1 \
    scenario.horizon=2.0 scenario.dt=0.005 \
    hydra/launcher=slurm hydra.launcher.partition="$PARTITION" hydra.launcher.timeout_min=10 \
    hydra.launcher.mem_gb=1 hydra.sweep.dir="$SWEEP" store.root="$SMOKE" progress=false
sweep_rc=$?
set -e
sweep_s=$(secs "$t0" "$(now)")
((sweep_rc != 124)) || die "the sweep did not end within $SWEEP_TIMEOUT s (SWEEP_TIMEOUT)"
say "sweep exited $sweep_rc after $sweep_s s"
for _ in $(seq 100); do [[ -z $(squeue -h -t pending,running,completing -o %i) ]] && break; sleep 0.1; done
say "SLURM's record of the jobs:"
squeue -t all -h -o '  job %i  %T  on %N  (%M)' | sort

# ------------------------------------------------------------------------------------------------ 4. report
t0=$(now)
set +e
HDF5_USE_FILE_LOCKING=FALSE "$ALSL" report sweep="$SWEEP" store.root="$SMOKE" out="$REPORT"
report_rc=$?
set -e
report_s=$(secs "$t0" "$(now)")
say "report exited $report_rc after $report_s s"

complete=$("$PYTHON" - "$REPORT/sweep.csv" <<'EOF' || echo 0
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1], newline="")))
runs = {r for row in rows if row["status"] == "complete" for r in row["runs"].split(";") if r}
print(len(runs))
EOF
)
say "sweep.csv: $complete complete runs of 4"

stop_cluster || die "processes of the cluster are still running"
total_s=$(secs "$T0" "$(now)")
cat > "$SMOKE/cluster_smoke.json" <<EOF
{"install_s": $install_s, "slurm_start_s": $start_s, "bank_s": $bank_s, "sweep_s": $sweep_s, "report_s": $report_s,
 "slurm_stop_s": $stop_s, "total_s": $total_s, "sweep_exit": $sweep_rc, "report_exit": $report_rc,
 "complete_runs": $complete, "cpus": $CPUS, "host": "$HOST"}
EOF
echo
echo "cluster-smoke: wall times on $HOST ($CPUS CPUs for SLURM; also in $SMOKE/cluster_smoke.json)"
row() { printf '  %-56s %9s\n' "$1" "$2"; }
row "install slurm-wlm + munge (apt-get)" "$( [[ $install_s == null ]] && echo "skipped" || echo "$install_s s")"
row "SLURM start-up (munged, slurmctld, slurmd -> node idle)" "$start_s s"
row "bank (offline-train + build-task-bank, local joblib)" "$bank_s s"
row "sweep: 4 online-run jobs through hydra/launcher=slurm" "$sweep_s s"
row "report sweep=" "$report_s s"
row "SLURM shut-down (every daemon by pid)" "$stop_s s"
row "total" "$total_s s"
echo "  sweep folder: $SWEEP   report: $REPORT/sweep.md"
((sweep_rc == 0)) || die "the sweep exited $sweep_rc"
((report_rc == 0)) || die "report sweep= exited $report_rc"
((complete == 4)) || die "sweep.csv lists $complete complete runs, not 4 (see $REPORT/sweep.md)"
say "OK: 4 jobs ran on SLURM, the report found 4 complete runs, no daemon left running"
