# Shared steps of the vendoring scripts (tools/vendor_graphiql.sh, tools/vendor_vega.sh),
# sourced by them. `parse_vendor_args` sets `check`, `dest` (where the files go) and `work` (a
# scratch directory, removed on exit); the scripts then set two arrays before calling the
# other functions:
#   packages: "name|npm spec|sha512 integrity|licence"
#   files:    "name|path inside the tarball|vendored file name"

# The npm spec (name@version) of the package called $1.
spec_of() { local p; for p in "${packages[@]}"; do IFS='|' read -r n s _ _ <<<"$p"; [[ $n == "$1" ]] && { echo "$s"; return; }; done; return 1; }

# npm pack every pinned version into $work/<name>/ and check its sha512 integrity.
fetch_packages() {
  local p name spec integrity tgz got
  for p in "${packages[@]}"; do
    IFS='|' read -r name spec integrity _ <<<"$p"
    mkdir -p "$work/$name"
    tgz="$(cd "$work/$name" && npm pack --silent --ignore-scripts "$spec" | tail -n 1)"
    got="sha512-$(node -e 'const c=require("crypto"),f=require("fs");process.stdout.write(c.createHash("sha512").update(f.readFileSync(process.argv[1])).digest("base64"))' "$work/$name/$tgz")"
    if [[ $got != "$integrity" ]]; then
      echo "integrity mismatch for $spec: got $got, want $integrity" >&2
      exit 1
    fi
    printf '%s\n' "$tgz" >"$work/$name/.tgz"
  done
}

# Extract only the listed files and copy them under their flat names into $dest.
extract_files() {
  local f name src out tgz
  for f in "${files[@]}"; do
    IFS='|' read -r name src out <<<"$f"
    tgz="$work/$name/$(cat "$work/$name/.tgz")"
    tar -xzf "$tgz" -C "$work/$name" "$src"
    cp "$work/$name/$src" "$dest/$out"
    chmod 0644 "$dest/$out"
  done
}

# parse_vendor_args NAME DEST_DEFAULT HELP_LINES "$@": no argument writes into DEST_DEFAULT,
# DIR into DIR, --check into a scratch directory to compare (`check_against_default`), -h the
# script's header lines HELP_LINES (a sed range such as 2,13).
parse_vendor_args() {
  local name="$1" default="$2" help="$3"
  shift 3
  dest_default="$default"
  check=0
  case "${1:-}" in
    --check) check=1; dest="" ;;
    -h|--help) sed -n "${help}p" "$0"; exit 0 ;;
    "") dest="$dest_default" ;;
    *) dest="$1" ;;
  esac
  work="$(mktemp -d "/tmp/vendor-$name.XXXXXX")"
  trap 'rm -rf "$work"' EXIT
  if [[ $check == 1 ]]; then dest="$work/out"; fi
  mkdir -p "$dest"
}

# With --check: compare every file written into $dest with the vendored one and exit, 0 when
# all are byte-identical (saying so for LABEL), 1 naming those that differ.
check_against_default() {
  local label="$1" out base status=0
  [[ $check == 1 ]] || return 0
  for out in "$dest"/*; do
    base="$(basename "$out")"
    if ! cmp -s "$out" "$dest_default/$base"; then
      echo "DIFFERS: $base" >&2
      status=1
    fi
  done
  if [[ $status == 0 ]]; then
    echo "vendored $label files are byte-identical to a fresh run"
  fi
  exit $status
}
