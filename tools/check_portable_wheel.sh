#!/usr/bin/env bash
# Builds gcnet's portable wheel, repairs it into a manylinux wheel, installs it into a clean virtual
# environment from which no compiler can be reached, and runs the test suite against that installed
# copy (issue 17). It answers: does the wheel we would upload work on a machine with only Python?
#
#   bash tools/check_portable_wheel.sh [--quick] [--keep] [--worktree] [--out DIR] [--wheel FILE]
#
#   --quick        a few test files (imports, command line, kernels, torch and Open3D methods) at the
#                  quick hypothesis profile, instead of the whole suite (~25 min on 2 cores)
#   --keep         leave the scratch folder in place (its path is printed first)
#   --worktree     build the working tree as it is, uncommitted edits included; by default the wheel is
#                  built from HEAD (git archive): a published wheel should be a commit
#   --out DIR      copy the checked manylinux wheel into DIR (e.g. dist/, to upload it)
#   --wheel FILE   skip the build: check this already repaired wheel (tests still come from HEAD or
#                  the working tree)
#
# Environment: PYTHON (the interpreter to build and test with; default python3), TMPDIR (where the
# scratch folder goes). Exits with pytest's status, or non-zero as soon as a step fails.
set -euo pipefail

REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
QUICK=0 KEEP=0 WORKTREE=0 OUT="" GIVEN_WHEEL=""
while [ $# -gt 0 ]; do
  case "$1" in
    --quick) QUICK=1 ;;
    --keep) KEEP=1 ;;
    --worktree) WORKTREE=1 ;;
    --out) OUT=$(mkdir -p "$2" && cd "$2" && pwd); shift ;;
    --wheel) GIVEN_WHEEL=$(realpath "$2"); shift ;;
    -h|--help) sed -n '2,19p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "unknown argument: $1 (see --help)" >&2; exit 2 ;;
  esac
  shift
done

# The real interpreter, not a pyenv shim: the venvs below must not depend on a shim on PATH.
PY=$("${PYTHON:-python3}" -c 'import sys; print(sys.executable)')
SCRATCH=$(mktemp -d "${TMPDIR:-/tmp}/gcnet-wheel-check.XXXXXX")
cleanup() {
  if [ "$KEEP" = 1 ]; then echo "scratch kept: $SCRATCH"; else rm -rf "$SCRATCH"; fi
}
trap cleanup EXIT
START=$SECONDS
step() { printf '\n== [%5ds] %s\n' $((SECONDS - START)) "$*"; }
fail() { echo "FAILED: $*" >&2; exit 1; }

step "scratch: $SCRATCH; interpreter: $PY ($("$PY" -c 'import platform; print(platform.python_version())'))"
date
uname -srm
echo "CPU cores: $(nproc)"

# --- source ------------------------------------------------------------------------------------
if [ "$WORKTREE" = 1 ]; then
  SRC=$REPO
  echo "source: the working tree of $REPO (uncommitted edits included)"
else
  SRC=$SCRATCH/src
  mkdir -p "$SRC"
  git -C "$REPO" archive --format=tar HEAD | tar -x -C "$SRC"
  echo "source: HEAD $(git -C "$REPO" rev-parse --short HEAD) of $REPO"
  if [ -n "$(git -C "$REPO" status --porcelain --untracked-files=no)" ]; then
    echo "note: the working tree has uncommitted edits; they are not in this wheel (--worktree builds them)"
  fi
fi

# --- build and repair --------------------------------------------------------------------------
BUILD_S=0
if [ -n "$GIVEN_WHEEL" ]; then
  step "checking the given wheel (no build)"
  WHEEL=$GIVEN_WHEEL
else
  step "build venv and the portable wheel (GCNET_ARCH=portable: no -march=native)"
  T=$SECONDS
  "$PY" -m venv "$SCRATCH/build-venv"
  BV=$SCRATCH/build-venv/bin
  # The build tools of pyproject.toml plus the repair tools, in a venv of their own; the build uses
  # them directly (--no-build-isolation) so that nothing else on PATH (a pyenv shim) is picked up.
  "$BV/python" -m pip install -q scikit-build-core pybind11 cmake ninja auditwheel patchelf
  # A fresh build folder in the scratch, so the checkout's build/ (an editable install's) is not touched.
  if ! (cd "$SRC" && PATH="$BV:$PATH" CMAKE_BUILD_PARALLEL_LEVEL=$(nproc) \
        "$BV/python" -m pip wheel . -v --no-deps --no-build-isolation -w "$SCRATCH/raw" \
        -Ccmake.define.GCNET_ARCH=portable -Cbuild-dir="$SCRATCH/build") > "$SCRATCH/build.log" 2>&1; then
    tail -n 60 "$SCRATCH/build.log"
    fail "the wheel build (whole log: $SCRATCH/build.log, --keep keeps it)"
  fi
  grep -E -- "-- (The CXX compiler identification|Found OpenMP_CXX|Found pybind11)" "$SCRATCH/build.log" || true
  # The portable build must not tune for this CPU anywhere (open3d_normals.cpp's -march=x86-64 is
  # the baseline, on purpose).
  if grep -q -- "-march=native" "$SCRATCH/build/build.ninja"; then
    fail "-march=native in $SCRATCH/build/build.ninja: GCNET_ARCH=portable was not applied"
  fi
  echo "no -march=native in the build commands"
  RAW=$(ls "$SCRATCH"/raw/gcnet-*.whl)
  step "auditwheel show (the raw wheel)"
  PATH="$BV:$PATH" auditwheel show "$RAW"
  step "auditwheel repair: bundle the non-manylinux libraries (libgomp), retag the wheel"
  # No --plat: auditwheel picks the oldest manylinux policy whose symbol versions the binary meets.
  PATH="$BV:$PATH" auditwheel repair "$RAW" -w "$SCRATCH/wheelhouse"
  WHEEL=$(ls "$SCRATCH"/wheelhouse/gcnet-*.whl)
  PATH="$BV:$PATH" auditwheel show "$WHEEL"
  BUILD_S=$((SECONDS - T))
fi
WHEEL_NAME=$(basename "$WHEEL")
WHEEL_MB=$(awk -v b="$(stat -c %s "$WHEEL")" 'BEGIN { printf "%.2f", b / 1e6 }')
TAG=$(echo "$WHEEL_NAME" | sed -E 's/^.*-([^-]+)\.whl$/\1/')
echo "wheel: $WHEEL_NAME, $WHEEL_MB MB"
case "$TAG" in *manylinux*) ;; *) fail "not a manylinux wheel: $TAG" ;; esac
# Eigen and nanoflann are header-only: they are compiled into gcnet/_native, and the wheel carries
# none of their files (nor any other header).
"$PY" - "$WHEEL" <<'EOF'
import sys, zipfile
names = zipfile.ZipFile(sys.argv[1]).namelist()
headers = [n for n in names if n.endswith((".h", ".hpp", ".hh"))]
libs = [n for n in names if ".so" in n.rsplit("/", 1)[-1]]
print("files in the wheel:", len(names), "| shared libraries:", ", ".join(libs))
sys.exit(f"headers in the wheel: {headers}" if headers else 0)
EOF

# --- a clean venv with no compiler reachable ---------------------------------------------------
step "clean venv; PATH with no compiler"
T=$SECONDS
"$PY" -m venv "$SCRATCH/venv"
V=$SCRATCH/venv/bin
# PATH is a folder of links to the venv's python and pip and a few basic tools: no gcc, g++, cc,
# c++, clang, cmake or ninja. CC and CXX point at /bin/false, so a build that tried would fail.
NOCC=$SCRATCH/nocc-bin
mkdir -p "$NOCC"
for t in python python3 pip; do ln -s "$V/$t" "$NOCC/$t"; done
for t in sh bash env cat ls mkdir rm cp mv ln uname id dirname basename readlink realpath head tail \
         grep sed sort wc tr touch date sleep true false; do
  if p=$(type -P "$t"); then ln -s "$p" "$NOCC/$t"; fi
done
# The environment the install and the tests run in: nothing inherited but HOME, the locale and
# pip's own settings (the package index, certificates, proxies); PYTHONPATH and the rest are gone.
CLEAN_ENV=(env -i "HOME=$HOME" "LANG=C.UTF-8" "PATH=$NOCC" "TMPDIR=$SCRATCH/tmp" CC=/bin/false CXX=/bin/false)
mkdir -p "$SCRATCH/tmp"
for var in $(compgen -e); do
  case "$var" in
    PIP_*|SSL_CERT_FILE|SSL_CERT_DIR|REQUESTS_CA_BUNDLE|http_proxy|https_proxy|HTTP_PROXY|HTTPS_PROXY|no_proxy|NO_PROXY)
      CLEAN_ENV+=("$var=${!var}") ;;
  esac
done
run_clean() { "${CLEAN_ENV[@]}" "$@"; }
echo "PATH=$NOCC: $(ls "$NOCC" | tr '\n' ' ')"
for t in gcc g++ cc c++ clang clang++ cmake ninja; do
  if found=$(run_clean "$NOCC/bash" -c "command -v $t"); then fail "$t is reachable: $found"; fi
  echo "$t: not found"
done

# Eigen's headers stay installed in /usr/include on a shared machine, but nothing here can use them:
# no compiler is reachable, the wheel holds no header, and every package comes as a wheel
# (--only-binary=:all:; the log is checked below for a build step).
step "install: torch (CPU), then the wheel with its extras [all] and the test tools"
# torch pinned first: a plain `torch` requirement could resolve to the multi-GB CUDA build.
run_clean "$V/python" -m pip install --only-binary=:all: torch==2.13.0 2>&1 | tee "$SCRATCH/install.log"
run_clean "$V/python" -m pip install --only-binary=:all: "$WHEEL[all]" pytest hypothesis scipy h5py \
  2>&1 | tee -a "$SCRATCH/install.log"
if grep -E "Building wheel|Running setup\.py|Preparing metadata \(pyproject\.toml\)|Getting requirements to build" \
     "$SCRATCH/install.log"; then
  fail "the install built something from source"
fi
echo "the install built nothing: every package, gcnet included, came as a wheel"
run_clean "$V/python" -m pip list --format=freeze | grep -i -E "^(gcnet|torch|open3d|numpy|scipy|h5py|pytest|hypothesis)=="
INSTALL_S=$((SECONDS - T))

# --- the tests, from a copy outside the checkout -----------------------------------------------
# Layout of the copy: <scratch>/checkout/tests (the tests), <scratch>/checkout/pyproject.toml (for
# pytest's settings only), <scratch>/shared -> the shared data beside the checkout (conftest.py reads
# <checkout>/../shared/data, so the data tests run rather than skip), and
# <scratch>/checkout/python/gcnet -> the installed package (test_optional_extras.py reads the
# package's sources from there: here, the installed ones). No gcnet source lies on sys.path.
step "tests: a copy of tests/ outside the checkout, against the installed wheel"
CHECK=$SCRATCH/checkout
mkdir -p "$CHECK/python"
cp -r "$SRC/tests" "$CHECK/tests"
find "$CHECK/tests" -name __pycache__ -prune -exec rm -rf {} +
cp "$SRC/pyproject.toml" "$CHECK/pyproject.toml"
GCNET_DIR=$(cd "$CHECK" && run_clean "$V/python" -c \
  'import os, gcnet; print(os.path.dirname(os.path.realpath(gcnet.__file__)))')
(cd "$CHECK" && run_clean "$V/python" -c \
  'import gcnet, gcnet._native as n; print("gcnet", gcnet.__version__, "from", gcnet.__file__); print("native:", n.__file__)')
case "$GCNET_DIR/" in
  "$REPO"/*|"$SRC"/*) fail "gcnet is imported from the source ($GCNET_DIR), not from the installed wheel" ;;
  "$SCRATCH/venv/"*) echo "gcnet resolves to the installed wheel: $GCNET_DIR" ;;
  *) fail "gcnet is imported from $GCNET_DIR, outside the clean venv" ;;
esac
ln -s "$GCNET_DIR" "$CHECK/python/gcnet"
echo "what the extension loads:"
ldd "$GCNET_DIR"/_native*.so
SHARED=$REPO/../shared
if [ -d "$SHARED/data" ]; then
  ln -s "$(cd "$SHARED" && pwd)" "$SCRATCH/shared"
  echo "shared data: $SCRATCH/shared -> $(cd "$SHARED" && pwd)"
else
  echo "no shared data at $SHARED/data: the tests that need it skip"
fi

# test_core_ctest.py configures and compiles the C++ core's own tests from the checkout with CMake
# and a compiler; it fails, by design, where they are missing, which is this check's premise. It
# runs in the checkout's CI, not against an installed wheel.
PYTEST_ARGS=(-p no:cacheprovider --deselect tests/test_core_ctest.py::test_core_ctest_suite_passes)
EXTRA_ENV=()
if [ "$QUICK" = 1 ]; then
  TESTS=(tests/test_package_imports.py tests/test_optional_extras.py tests/test_cli.py
         tests/test_grid_subsample.py tests/test_fpfh.py tests/test_register.py tests/test_learned.py
         tests/test_open3d_baseline.py)
  EXTRA_ENV=(GCNET_HYPOTHESIS_PROFILE=gcnet-quick)
  echo "quick subset: ${TESTS[*]}"
else
  TESTS=(tests)
fi
T=$SECONDS
set +e
(cd "$CHECK" && run_clean "${EXTRA_ENV[@]}" "$V/python" -m pytest -q "${PYTEST_ARGS[@]}" "${TESTS[@]}") \
  2>&1 | tee "$SCRATCH/pytest.log"
PYTEST_RC=${PIPESTATUS[0]}
set -e
TESTS_S=$((SECONDS - T))

if [ -n "$OUT" ] && [ "$PYTEST_RC" = 0 ]; then cp "$WHEEL" "$OUT/"; echo "copied to $OUT/$WHEEL_NAME"; fi
step "summary"
echo "wheel:  $WHEEL_NAME ($WHEEL_MB MB), platform tag $TAG"
echo "tests:  $(grep -E '[0-9]+ (passed|failed|error)' "$SCRATCH/pytest.log" | tail -n 1) (pytest exit $PYTEST_RC)"
echo "time:   build+repair ${BUILD_S}s, venv+install ${INSTALL_S}s, tests ${TESTS_S}s, total $((SECONDS - START))s"
exit "$PYTEST_RC"
