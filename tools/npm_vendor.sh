# Shared steps of the vendoring scripts (tools/vendor_graphiql.sh, tools/vendor_vega.sh),
# sourced by them. They set `work` (a scratch directory), `dest` (where the files go) and two
# arrays before calling these functions:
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
