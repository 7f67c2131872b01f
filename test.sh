#!/usr/bin/env bash
# The project's test command (the README's): sets up what the tests need
# beside Rust on a fresh machine, then runs every test of the workspace,
# the ones that need that set-up included, without stopping at the first
# failing test binary.
#
#   ./test.sh                 # everything, in lanes (below)
#   ./test.sh --test hil      # extra arguments go to one cargo test, no lanes
#
# Set-up, each step only when missing:
# - Debian packages: systemd (systemd-analyze checks the units), chromium
#   and chromium-driver (the dashboard in a real browser); for the tests on
#   the real kernel's CAN stack, in a VM (tests/vm/run.sh): qemu-system-x86,
#   linux-image-amd64 (Debian's kernel, with vcan), busybox-static (the
#   VM's initramfs), can-utils, iproute2, kmod; with sudo when not root;
# - a Python venv of the project's own, .venv/, with
#   tests/python/requirements.txt (python-can, canopen, mcap: the
#   independent implementations the tests check ours against; virtme-ng,
#   which boots the VM; maturin, eclipse-zenoh, numpy, pandas and pytest
#   for the project's own Python package, python/, which is then built
#   into the venv; FMPy, which validates and runs the crane FMU and whose
#   FMI headers compile the tests' C FMU with the system's cc);
# - tests/node/node_modules from tests/node/package-lock.json (npm ci: the
#   Foxglove WebSocket protocol's reference client, @foxglove/ws-protocol),
#   with Debian's nodejs and npm when missing.
# Plain `cargo test` needs none of it: it lists those tests as ignored,
# with what each needs.
set -euo pipefail
root="$(cd "$(dirname "$0")" && pwd)"
cd "$root"

if ! command -v cargo >/dev/null 2>&1; then
  echo "cargo not found: this project needs a Rust toolchain (rustup, stable >= 1.88)" >&2
  exit 1
fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  SUDO="sudo"
fi
need_debian=()
command -v systemd-analyze >/dev/null 2>&1 || need_debian+=(systemd)
command -v chromium >/dev/null 2>&1 || need_debian+=(chromium)
command -v chromedriver >/dev/null 2>&1 || need_debian+=(chromium-driver)
python3 -c "import venv, ensurepip" >/dev/null 2>&1 || need_debian+=(python3-venv)
command -v qemu-system-x86_64 >/dev/null 2>&1 || need_debian+=(qemu-system-x86)
ls /boot/vmlinuz-*-amd64 >/dev/null 2>&1 || need_debian+=(linux-image-amd64)
dpkg -s busybox-static >/dev/null 2>&1 || need_debian+=(busybox-static)
command -v candump >/dev/null 2>&1 || need_debian+=(can-utils)
command -v ip >/dev/null 2>&1 || need_debian+=(iproute2)
command -v modprobe >/dev/null 2>&1 || need_debian+=(kmod)
# The tests' own FMU is C (tests/fmu/twist_paper.c); cargo links with cc too.
command -v cc >/dev/null 2>&1 || need_debian+=(gcc)
command -v node >/dev/null 2>&1 || need_debian+=(nodejs)
command -v npm >/dev/null 2>&1 || need_debian+=(npm)
if [ ${#need_debian[@]} -gt 0 ]; then
  echo "test.sh: installing Debian packages: ${need_debian[*]}" >&2
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "test.sh: no apt-get here: install ${need_debian[*]} by hand" >&2
    exit 1
  fi
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need_debian[@]}"
fi

venv="$root/.venv"
requirements="$root/tests/python/requirements.txt"
stamp="$venv/.requirements"
# The venv is set up while cargo builds the tests (pip's downloads and
# cargo's compiling overlap: on a clean clone here pip took 1 min 47 s
# before the build began); the tests wait for both.
venv_pid=""
if [ ! -x "$venv/bin/python" ] || ! cmp -s "$requirements" "$stamp"; then
  echo "test.sh: setting up the Python venv $venv (beside the build)" >&2
  (
    python3 -m venv "$venv" &&
      "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$requirements" &&
      cp "$requirements" "$stamp"
  ) &
  venv_pid=$!
fi
export RTG_PYTHON="$venv/bin/python"

# The node packages likewise, beside the build (npm ci: exactly the lock).
node_dir="$root/tests/node"
node_stamp="$node_dir/node_modules/.package-lock.json"
node_pid=""
if [ ! -f "$node_stamp" ] || [ "$node_dir/package-lock.json" -nt "$node_stamp" ]; then
  echo "test.sh: installing the node packages of $node_dir (beside the build)" >&2
  (cd "$node_dir" && npm ci --no-audit --no-fund --loglevel=error) &
  node_pid=$!
fi

export CARGO_TERM_COLOR="${CARGO_TERM_COLOR:-auto}"
build_rc=0
cargo test --workspace --locked --no-run "$@" || build_rc=$?
if [ -n "$venv_pid" ] && ! wait "$venv_pid"; then
  echo "test.sh: setting up the Python venv failed (pip install -r $requirements)" >&2
  exit 1
fi
if [ -n "$node_pid" ] && ! wait "$node_pid"; then
  echo "test.sh: installing the node packages failed (npm ci in $node_dir)" >&2
  exit 1
fi
[ "$build_rc" -eq 0 ] || exit "$build_rc"

# The project's Python package (python/, its own cargo workspace: an
# extension module's test binaries could not link libpython), built into
# the venv in the dev profile, as the tests use it (tests/tests/python_law.rs).
if ! (cd "$root/python" && VIRTUAL_ENV="$venv" "$venv/bin/maturin" develop --quiet); then
  echo "test.sh: building the Python package failed (maturin develop in $root/python)" >&2
  exit 1
fi

# With arguments, exactly what they select, in one cargo test.
if [ $# -gt 0 ]; then
  exec cargo test --workspace --locked --no-fail-fast "$@" -- --include-ignored
fi

# Everything, in lanes. Most of the run is waiting, not computing (alone,
# the tests of tests/ took 512 s of wall time for 435 s of CPU on 2 cores,
# the two VM tests 390 s of one core): so the VM tests run beside the tests
# that mostly wait on wall clocks (real-time loops, timeouts, services
# starting), and the tests that compute run after the VM, never beside it:
# a second core taken from qemu's emulation slows the guest's real-time
# gateway, and two VMs at once stall each other (kernel_can's ONE_VM).
# A test file of any crate's tests/ named in neither list runs in the last
# lane.
vm_tests=(kernel_can units)
waiting_tests=(interop loop_lockstep deploy soak link service_manager virtual_bus operator_auth monitor foxglove irl_guard sweep_short)
computing_tests=()
for file in "$root"/*/tests/*.rs; do
  name="$(basename "$file" .rs)"
  case " ${vm_tests[*]} ${waiting_tests[*]} " in
    *" $name "*) ;;
    *) computing_tests+=("$name") ;;
  esac
done
test_args() { for name in "$@"; do printf -- '--test\n%s\n' "$name"; done; }
# One lane: a cargo test whose every line is prefixed with the lane's name
# (lanes interleave), its status written for the summary.
lane() {
  local name="$1"
  shift
  local started=$SECONDS rc=0
  cargo test --locked --no-fail-fast "$@" -- --include-ignored 2>&1 | sed -u "s/^/[$name] /" || rc=1
  echo "test.sh: lane $name $([ $rc -eq 0 ] && echo passed || echo FAILED) in $((SECONDS - started)) s"
  return $rc
}
mapfile -t vm_args < <(test_args "${vm_tests[@]}")
mapfile -t waiting_args < <(test_args "${waiting_tests[@]}")
mapfile -t computing_args < <(test_args "${computing_tests[@]}")
# Every lane selects from the whole workspace, so that each builds with the
# features the build above unified (a package left out would rebuild its
# dependencies with fewer).
failed=0
lane waiting --workspace "${waiting_args[@]}" &
waiting_pid=$!
lane vm --workspace "${vm_args[@]}" || failed=1
lane computing --workspace --lib --bins "${computing_args[@]}" || failed=1
wait "$waiting_pid" || failed=1
exit "$failed"
