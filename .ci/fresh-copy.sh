# Sourced by .ci/sanitize and .ci/tsan: `fresh_copy NAME` copies the working
# tree (tracked and untracked, not ignored files) to a temporary folder that is
# removed on exit, moves there ($work) and activates a new virtual environment
# in it, so that neither the checkout's build outputs nor the environment in use
# are touched by an instrumented build.
fresh_copy() {
  work=$(mktemp -d "${TMPDIR:-/tmp}/dempar-$1.XXXXXX") || return 1
  trap 'rm -rf "$work"' EXIT
  git ls-files -z --cached --others --exclude-standard | xargs -0 cp --parents -t "$work" || return 1
  cd "$work" || return 1
  python3 -m venv venv || return 1
  # shellcheck disable=SC1091
  . venv/bin/activate
  python -m pip install -q --upgrade pip
}
