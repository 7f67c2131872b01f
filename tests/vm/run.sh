#!/usr/bin/env bash
# Runs a command inside a virtual machine with Debian's own kernel, which
# has SocketCAN (vcan, can_raw) and netem, where this machine's kernel has
# none (../shared/notes/vm-socketcan.md has what was checked).
#
#   tests/vm/run.sh [--timeout SECONDS] [--rwdir DIR] [--cpus N] [--systemd] -- COMMAND [ARGS...]
#
# The guest is virtme-ng (vng, from the project's .venv) on qemu with one
# CPU (--cpus: more) and software emulation (the host's KVM cannot run Debian's kernel).
# It sees the host's files as they are (binaries built here run there), has
# no network device (loopback only: every process of a test runs in the
# guest), and can write only to DIR (--rwdir, default: a fresh directory
# under target/vm). Before COMMAND the guest loads vcan and can_raw and
# brings up vcan0. COMMAND's output comes back on this script's stdout and
# its exit code is this script's; after --timeout (default 300 s) the VM is
# killed (exit 124) and nothing is left running.
#
# --systemd: systemd is the guest's PID 1 (the host's own systemd, on the
# host's files) and COMMAND runs as a service of it (systemd-run-generator's
# kernel-command-line.service, the boot's only target), so a test can
# `systemctl start` units as a crane's PC would; the guest powers off when
# it ends. Two things make the host's files boot as a machine: `container=`
# (empty) tells PID 1 it is not in a container (this host's root has a
# /.dockerenv), and the run's arguments reach the generators through
# SYSTEMD_PROC_CMDLINE (systemd.setenv): a generator is not PID 1 and still
# finds /.dockerenv, so it would read PID 1's own argv, not the kernel's.
# A boot to COMMAND takes about 50 s.
#
# Needs (./test.sh installs them): Debian's qemu-system-x86,
# linux-image-amd64, busybox-static (virtme-ng builds the guest's initramfs
# with it), can-utils, iproute2, kmod; PyPI's virtme-ng in .venv. A boot
# takes 20-25 s; the HIL test in tests/tests/kernel_can.rs about 40 s.
set -euo pipefail
root="$(cd "$(dirname "$0")/../.." && pwd)"
timeout_s=300
rwdir=""
systemd=0
cpus=1
while [ $# -gt 0 ]; do
  case "$1" in
    --timeout) timeout_s="$2"; shift 2 ;;
    --rwdir) rwdir="$2"; shift 2 ;;
    --systemd) systemd=1; shift ;;
    --cpus) cpus="$2"; shift 2 ;;
    --) shift; break ;;
    *) echo "tests/vm/run.sh: unknown option $1 (the command goes after --)" >&2; exit 2 ;;
  esac
done
if [ $# -eq 0 ]; then
  echo "tests/vm/run.sh: no command given (tests/vm/run.sh -- COMMAND)" >&2
  exit 2
fi
vng="${RTG_VNG:-$root/.venv/bin/vng}"
missing=()
[ -x "$vng" ] || missing+=("virtme-ng in $root/.venv (PyPI)")
command -v qemu-system-x86_64 >/dev/null 2>&1 || missing+=("qemu-system-x86 (Debian)")
command -v candump >/dev/null 2>&1 || missing+=("can-utils (Debian)")
dpkg -s busybox-static >/dev/null 2>&1 || missing+=("busybox-static (Debian)")
kernel=$(ls /boot/vmlinuz-*-amd64 2>/dev/null | sort -V | tail -1 || true)
[ -n "$kernel" ] || missing+=("linux-image-amd64 (Debian)")
if [ ${#missing[@]} -gt 0 ]; then
  echo "tests/vm/run.sh: missing: ${missing[*]}; ./test.sh installs them" >&2
  exit 3
fi
if [ -z "$rwdir" ]; then
  mkdir -p "$root/target/vm"
  rwdir=$(mktemp -d "$root/target/vm/run.XXXXXX")
fi
mkdir -p "$rwdir"
rwdir="$(cd "$rwdir" && pwd)"

# The guest's side: CAN up, then the command, its exit code passed on.
# Under systemd nobody has mounted DIR (virtme's init did not run): the
# script mounts it (virtme's 9p tag for it) and leaves its exit code there.
guest="$rwdir/guest.sh"
exit_file="$rwdir/exit-code"
rm -f "$exit_file"
{
  echo '#!/bin/bash'
  if [ "$systemd" = 1 ]; then
    echo 'exec > /dev/ttyS0 2>&1'
    printf 'mount -t 9p -o trans=virtio,version=9p2000.L,msize=512000 virtme.initmount0 %q\n' "$rwdir"
  fi
  echo 'set -e'
  echo 'modprobe vcan; modprobe can_raw; modprobe sch_netem 2>/dev/null || true'
  echo 'ip link add dev vcan0 type vcan; ip link set up vcan0'
  echo 'set +e'
  printf 'cd %q\n' "$PWD"
  printf '%q ' "$@"
  echo
  echo 'rc=$?'
  printf 'echo $rc > %q; sync\n' "$exit_file"
  echo 'exit $rc'
} > "$guest"
chmod +x "$guest"

vng_args=(--disable-kvm --cpus "$cpus" -m 1G --run "$kernel" --rwdir="$rwdir")
if [ "$systemd" = 1 ]; then
  # Masked: what a guest without devices or network only waits for under
  # software emulation. systemd-tmpfiles-setup empties /tmp at boot, and
  # the guest's /tmp is the host's over 9p: it walked every file of it (a
  # CI clone's target directory: 110 s of a 165 s boot, and a units test
  # killed by its timeout); a test that needs /tmp mounts its own. udev's
  # coldplug loads a module for every emulated device; time sync fails
  # and restarts without a network. vcan and the rest are loaded by name.
  # They go on SYSTEMD_PROC_CMDLINE (the generators read that, not the
  # kernel's), quoted: the kernel splits its command line at spaces.
  masks="systemd.mask=systemd-tmpfiles-setup.service systemd.mask=systemd-udev-trigger.service"
  masks+=" systemd.mask=systemd-timesyncd.service"
  vng_args+=(--systemd --append "container="
    --append "systemd.setenv=\"SYSTEMD_PROC_CMDLINE=systemd.run=$guest systemd.run_success_action=poweroff systemd.run_failure_action=poweroff $masks\"")
else
  vng_args+=(--exec "$guest")
fi

# vng's own launcher (virtme-run) must be on PATH; its output piped through
# cat, or qemu garbles it (the notes' pitfall 1).
export PATH="$(dirname "$vng"):$PATH"
set -o pipefail
set +e
timeout --kill-after=10 "$timeout_s" "$vng" "${vng_args[@]}" 2>&1 | cat
rc=$?
set -e
if [ "$systemd" = 1 ] && [ "$rc" = 0 ]; then
  # The guest powers off whatever the command's outcome: its code is in DIR.
  if [ -s "$exit_file" ]; then
    rc=$(cat "$exit_file")
  else
    echo "tests/vm/run.sh: the guest ended without the command's exit code (did systemd start it?)" >&2
    rc=125
  fi
fi
exit "$rc"
