#!/usr/bin/env bash
# A throw-away single-node Slurm cluster on this machine, for `pytest -m slurm` and for trying `drops batch
# --executor slurm`: munged, MariaDB + slurmdbd (accounting, so `sacct` answers), slurmctld and slurmd, all run
# as root without systemd or cgroups. Everything it writes lives under $DROPS_SLURM_ROOT (default
# $TMPDIR/drops-slurm, /tmp/drops-slurm without TMPDIR); nothing goes to /etc/slurm. Slurm's commands find the cluster through SLURM_CONF:
#
#   tools/slurm-local.sh start        # prints the SLURM_CONF line to export
#   eval "$(tools/slurm-local.sh env)"
#   tools/slurm-local.sh status | stop
#
# Needs root and the Debian/Ubuntu packages slurmctld slurmd slurmdbd slurm-client munge mariadb-server
# (`start` installs them with apt-get when DROPS_SLURM_INSTALL=1). The node offers all CPUs and
# DROPS_SLURM_MEM_MB of memory (default 16000) and sets no default memory per CPU, so a job that asks for no
# memory gets the whole node: `drops batch` must size its jobs itself.
# `stop` ends only the daemons this script started (their pid files under $DROPS_SLURM_ROOT/run).
set -euo pipefail

ROOT=${DROPS_SLURM_ROOT:-${TMPDIR:-/tmp}/drops-slurm}
PORT_BASE=${DROPS_SLURM_PORT_BASE:-16810}     # slurmctld, slurmd, slurmdbd, mariadb: PORT_BASE + 7, 8, 9, 10
MEM_MB=${DROPS_SLURM_MEM_MB:-16000}
PARTITION=${DROPS_SLURM_PARTITION:-debug}
ETC=$ROOT/etc RUN=$ROOT/run LOGS=$ROOT/log
CONF=$ETC/slurm.conf
SOCK=$ROOT/mysql-run/mariadb.sock
NODE=$(hostname -s)
DAEMONS="slurmd slurmctld slurmdbd mariadbd munged"   # stop order; start is the reverse

die() { echo "slurm-local: $*" >&2; exit 1; }

retry() {  # retry SECONDS COMMAND...: run COMMAND once a second until it succeeds
  local left=$1; shift
  until "$@" >/dev/null 2>&1; do
    left=$((left - 1)); [ "$left" -gt 0 ] || { echo "slurm-local: gave up waiting for: $*" >&2; return 1; }
    sleep 1
  done
}

alive() { [ -s "$RUN/$1.pid" ] && kill -0 "$(cat "$RUN/$1.pid")" 2>/dev/null; }

need_packages() {
  local missing=""
  for c in slurmctld slurmd slurmdbd sbatch sacct munged mariadbd mariadb-install-db; do
    command -v "$c" >/dev/null || missing="$missing $c"
  done
  [ -z "$missing" ] && return 0
  [ "${DROPS_SLURM_INSTALL:-0}" = 1 ] || die "missing:$missing (install slurmctld slurmd slurmdbd slurm-client munge mariadb-server, or rerun with DROPS_SLURM_INSTALL=1)"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    slurmctld slurmd slurmdbd slurm-client munge mariadb-server >/dev/null
}

start_munge() {
  if munge -n 2>/dev/null | unmunge >/dev/null 2>&1; then return 0; fi   # a munged already answers
  [ -s /etc/munge/munge.key ] || { mungekey --create; chown munge:munge /etc/munge/munge.key; chmod 400 /etc/munge/munge.key; }
  mkdir -p /run/munge && chown munge:munge /run/munge
  runuser -u munge -- munged --pid-file=/run/munge/drops-munged.pid || die "munged did not start"
  retry 10 test -s /run/munge/drops-munged.pid || die "munged wrote no pid file"
  cp /run/munge/drops-munged.pid "$RUN/munged.pid"
  retry 10 sh -c 'munge -n | unmunge'
}

start_mariadb() {
  alive mariadbd && return 0
  if [ ! -d "$ROOT/db/mysql" ]; then
    mkdir -p "$ROOT/db" && chown mysql:mysql "$ROOT/db"
    mariadb-install-db --user=mysql --datadir="$ROOT/db" --skip-test-db >"$LOGS/mariadb-install.log" 2>&1 \
      || die "mariadb-install-db failed, see $LOGS/mariadb-install.log"
  fi
  mkdir -p "$ROOT/mysql-run" && chown mysql:mysql "$ROOT/mysql-run"
  mariadbd --no-defaults --user=mysql --datadir="$ROOT/db" --socket="$SOCK" --port=$((PORT_BASE + 10)) \
    --bind-address=127.0.0.1 --pid-file="$ROOT/mysql-run/mariadbd.pid" --innodb-buffer-pool-size=32M \
    --log-error="$LOGS/mariadb.log" >/dev/null 2>&1 &
  echo $! >"$RUN/mariadbd.pid"
  retry 30 mariadb --no-defaults --socket="$SOCK" -u root -e 'select 1' || die "MariaDB did not start, see $LOGS/mariadb.log"
  mariadb --no-defaults --socket="$SOCK" -u root -e "CREATE DATABASE IF NOT EXISTS drops_slurm_acct;
    CREATE USER IF NOT EXISTS 'slurm'@'127.0.0.1' IDENTIFIED BY 'drops-local';
    GRANT ALL ON drops_slurm_acct.* TO 'slurm'@'127.0.0.1'; FLUSH PRIVILEGES;"
}

write_configs() {
  cat >"$ETC/slurmdbd.conf" <<EOF
AuthType=auth/munge
DbdAddr=127.0.0.1
DbdHost=localhost
DbdPort=$((PORT_BASE + 9))
SlurmUser=root
PidFile=$RUN/slurmdbd.pid
LogFile=$LOGS/slurmdbd.log
StorageType=accounting_storage/mysql
StorageHost=127.0.0.1
StoragePort=$((PORT_BASE + 10))
StorageUser=slurm
StoragePass=drops-local
StorageLoc=drops_slurm_acct
EOF
  chmod 600 "$ETC/slurmdbd.conf"
  cat >"$CONF" <<EOF
ClusterName=drops-local
SlurmctldHost=$NODE(127.0.0.1)
SlurmctldPort=$((PORT_BASE + 7))
SlurmdPort=$((PORT_BASE + 8))
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
StateSaveLocation=$ROOT/spool/ctld
SlurmdSpoolDir=$ROOT/spool/d
SlurmctldPidFile=$RUN/slurmctld.pid
SlurmdPidFile=$RUN/slurmd.pid
SlurmctldLogFile=$LOGS/slurmctld.log
SlurmdLogFile=$LOGS/slurmd.log
AccountingStorageType=accounting_storage/slurmdbd
AccountingStorageHost=localhost
AccountingStoragePort=$((PORT_BASE + 9))
JobAcctGatherType=jobacct_gather/linux
JobCompType=jobcomp/none
ReturnToService=2
MinJobAge=600
KillWait=5
InactiveLimit=0
NodeName=$NODE NodeAddr=127.0.0.1 CPUs=$(nproc) RealMemory=$MEM_MB State=UNKNOWN
PartitionName=$PARTITION Nodes=$NODE Default=YES MaxTime=INFINITE State=UP
EOF
}

start() {
  [ "$(id -u)" = 0 ] || die "must run as root (slurmd starts jobs as their users)"
  need_packages
  mkdir -p "$ETC" "$RUN" "$LOGS" "$ROOT/spool/ctld" "$ROOT/spool/d"
  export SLURM_CONF=$CONF
  start_munge
  start_mariadb
  write_configs
  alive slurmdbd || slurmdbd
  retry 30 sacctmgr -i -n show cluster || die "slurmdbd did not answer, see $LOGS/slurmdbd.log"
  sacctmgr -i -n show cluster format=cluster | grep -q drops-local || sacctmgr -i add cluster drops-local >/dev/null
  alive slurmctld || slurmctld
  retry 30 scontrol ping || die "slurmctld did not answer, see $LOGS/slurmctld.log"
  alive slurmd || slurmd
  retry 60 sh -c "sinfo -h -n $NODE -o %t | grep -Eq '^(idle|mix|alloc)'" || die "node $NODE not up, see $LOGS/slurmd.log"
  retry 30 srun -p "$PARTITION" -t 1 true || die "a test job did not run, see $LOGS/slurmctld.log"
  echo "slurm-local: cluster drops-local up ($NODE, partition $PARTITION, $(nproc) CPUs, $MEM_MB MB)"
  echo "export SLURM_CONF=$CONF"
}

stop() {
  for d in $DAEMONS; do
    alive "$d" || { rm -f "$RUN/$d.pid"; continue; }
    pid=$(cat "$RUN/$d.pid"); kill "$pid"
    for _ in $(seq 30); do kill -0 "$pid" 2>/dev/null || break; sleep 0.5; done
    echo "slurm-local: stopped $d ($pid)"; rm -f "$RUN/$d.pid"
  done
}

status() {
  for d in munged mariadbd slurmdbd slurmctld slurmd; do
    if alive "$d"; then echo "$d: running ($(cat "$RUN/$d.pid"))"; else echo "$d: not started here"; fi
  done
  SLURM_CONF=$CONF sinfo 2>/dev/null || true
}

case ${1:-start} in
  start) start ;;
  stop) stop ;;
  status) status ;;
  env) echo "export SLURM_CONF=$CONF" ;;
  *) echo "usage: $0 start|stop|status|env" >&2; exit 2 ;;
esac
