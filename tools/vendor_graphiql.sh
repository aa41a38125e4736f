#!/usr/bin/env bash
# Vendor the GraphiQL playground's JavaScript and CSS into ipalm/schema/static/graphiql/.
#
# The versions are the ones strawberry-graphql 0.345's built-in GraphiQL page loads
# from a CDN; the vendored files are byte-identical to those (same SRI hashes).
# Everything comes from the npm registry via `npm pack`, and each tarball is checked
# against the pinned sha512 integrity before anything is extracted.
#
# Usage:
#   tools/vendor_graphiql.sh            regenerate the vendored files in place
#   tools/vendor_graphiql.sh --check    regenerate into a temp dir and compare
#                                       byte for byte with the files in the repo
#   tools/vendor_graphiql.sh DIR        write into DIR instead
#
# index.html in the target directory is hand-written and never touched.
# Needs: bash, npm, node, tar, sha256sum, cmp.
set -euo pipefail

repo_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dest_default="$repo_root/ipalm/schema/static/graphiql"

check=0
case "${1:-}" in
  --check) check=1; dest="" ;;
  -h|--help) sed -n '2,17p' "$0"; exit 0 ;;
  "") dest="$dest_default" ;;
  *) dest="$1" ;;
esac

work="$(mktemp -d /tmp/vendor-graphiql.XXXXXX)"
trap 'rm -rf "$work"' EXIT
if [[ $check == 1 ]]; then dest="$work/out"; fi
mkdir -p "$dest"

# name|npm spec|sha512 integrity (npm view <spec> dist.integrity)|licence (package.json)
packages=(
  "react|react@18.2.0|sha512-/3IjMdb2L9QbBdWiW5e3P2/npwMBaU9mHCSCUzNln0ZCYbcfTsGbTJrU/kGemdH2IWmB2ioZ+zkxtmq6g09fGQ==|MIT"
  "react-dom|react-dom@18.2.0|sha512-6IMTriUmvsjHUjNtEDudZfuDQUoWXVxKHhlEGSk81n4YFS+r/Kl99wXiwlVXtPBtJenozv2P+hxDsw9eA7Xo6g==|MIT"
  "graphiql|graphiql@3.8.3|sha512-cuPDYtXVKV86Pu5PHBX642Odi/uVEE2y1Jxq5rGO/Qy1G2lRp7ZZ7a/T30RzxhuLSWo9zUbzq0P3U49//H0Ugw==|MIT"
  "plugin-explorer|@graphiql/plugin-explorer@1.0.2|sha512-9j+kg2UjtLZD5EBmGjeWHkoVVxtbShYg2DzbUVebibnZYZM/iMBEF4vaccXJIAm5KaomIPLx0aoNs4LbODyc3Q==|MIT"
  "graphiql-explorer|graphiql-explorer@0.9.0|sha512-fZC/wsuatqiQDO2otchxriFO0LaWIo/ovF/CQJ1yOudmY0P7pzDiP+l9CEHUiWbizk3e99x6DQG4XG1VxA+d6A==|MIT"
  "entities|entities@4.5.0|sha512-V0hjH4dGPh9Ao5p0MoRY6BVqtwCjhz6vI5LT8AJ55H+4g9/4vbHx1I54fS0XuclLhDHArPQCiMjDxjaL8fPxhw==|BSD-2-Clause"
)

# name|path inside the tarball|vendored file name
files=(
  "react|package/umd/react.production.min.js|react.production.min.js"
  "react-dom|package/umd/react-dom.production.min.js|react-dom.production.min.js"
  "graphiql|package/graphiql.min.js|graphiql.min.js"
  "graphiql|package/graphiql.min.css|graphiql.min.css"
  "plugin-explorer|package/dist/index.umd.js|plugin-explorer.umd.js"
  "plugin-explorer|package/dist/style.css|plugin-explorer.css"
  "react|package/LICENSE|LICENSE.react"
  "react-dom|package/LICENSE|LICENSE.react-dom"
  "graphiql|package/LICENSE|LICENSE.graphiql"
  "graphiql-explorer|package/LICENSE|LICENSE.graphiql-explorer"
  "entities|package/LICENSE|LICENSE.entities"
)

spec_of() { local p; for p in "${packages[@]}"; do IFS='|' read -r n s _ _ <<<"$p"; [[ $n == "$1" ]] && { echo "$s"; return; }; done; return 1; }

# 1. npm pack every pinned version and check its integrity.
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

# 2. Extract only the needed files and copy them under flat names.
for f in "${files[@]}"; do
  IFS='|' read -r name src out <<<"$f"
  tgz="$work/$name/$(cat "$work/$name/.tgz")"
  tar -xzf "$tgz" -C "$work/$name" "$src"
  cp "$work/$name/$src" "$dest/$out"
  chmod 0644 "$dest/$out"
done

# @graphiql/plugin-explorer ships no LICENSE file; its package.json says MIT and it
# lives in the graphql/graphiql monorepo, whose graphiql package carries this text.
{
  echo "@graphiql/plugin-explorer 1.0.2 ships no LICENSE file in its npm tarball."
  echo "Its package.json declares \"license\": \"MIT\"; it is developed in the same"
  echo "repository (github.com/graphql/graphiql) as graphiql, whose licence text follows."
  echo "Its UMD bundle also includes graphiql-explorer 0.9.0 (MIT, see LICENSE.graphiql-explorer)."
  echo
  cat "$work/graphiql/package/LICENSE"
} >"$dest/LICENSE.plugin-explorer"
chmod 0644 "$dest/LICENSE.plugin-explorer"

# 3. README with versions, sources and checksums (deterministic: no dates).
{
  cat <<'EOF'
# Vendored GraphiQL playground assets

Served by ipalm at `/static/graphiql/`; `index.html` is ipalm's own page and loads
only these files, so the playground works on networks without internet access.

The versions are those strawberry-graphql 0.345's built-in GraphiQL page loads from
a CDN, and the files are byte-identical to them (their SHA-384 matches strawberry's
`integrity` attributes). js-cookie, which strawberry loads only to read Django's
`csrftoken` cookie, is not needed and not vendored.

Everything except `index.html` is generated by `tools/vendor_graphiql.sh`
(`npm pack` of the pinned versions, each tarball checked against its sha512
integrity); `tools/vendor_graphiql.sh --check` verifies the files here are
byte-identical to a fresh run. Do not edit them by hand.

| file | package | version | path in tarball | licence | SHA-256 |
| --- | --- | --- | --- | --- | --- |
EOF
  for f in "${files[@]}"; do
    IFS='|' read -r name src out <<<"$f"
    spec="$(spec_of "$name")"
    pkg="${spec%@*}"; ver="${spec##*@}"
    lic=""
    for p in "${packages[@]}"; do IFS='|' read -r n _ _ l <<<"$p"; [[ $n == "$name" ]] && lic="$l"; done
    sum="$(sha256sum "$dest/$out" | cut -d' ' -f1)"
    echo "| \`$out\` | $pkg | $ver | \`$src\` | $lic | \`$sum\` |"
  done
  sum="$(sha256sum "$dest/LICENSE.plugin-explorer" | cut -d' ' -f1)"
  echo "| \`LICENSE.plugin-explorer\` | @graphiql/plugin-explorer | 1.0.2 | (none shipped; written by the script from graphiql's \`package/LICENSE\`) | MIT | \`$sum\` |"
  cat <<'EOF'

The four packages whose code is vendored (react, react-dom, graphiql,
@graphiql/plugin-explorer) declare `"license": "MIT"` in their package.json, and the
LICENSE files they ship are the MIT licence. The bundles contain third-party code:
`plugin-explorer.umd.js` bundles graphiql-explorer 0.9.0 (MIT), and
`graphiql.min.js` bundles graphiql's npm dependencies (@graphiql/react,
@graphiql/toolkit, codemirror 5, codemirror-graphql, graphql, graphql-language-service,
markdown-it, radix-ui, headlessui, framer-motion, ...), all declared MIT, except
markdown-it's dependency `entities` (4.x, BSD-2-Clause), whose licence is kept here as
`LICENSE.entities` (taken from entities 4.5.0, the newest 4.x). The bundles reference
source maps (`*.map`) that are not vendored; browsers only request them with
developer tools open.
EOF
} >"$dest/README.md"
chmod 0644 "$dest/README.md"

if [[ $check == 1 ]]; then
  status=0
  for out in "$dest"/*; do
    base="$(basename "$out")"
    if ! cmp -s "$out" "$dest_default/$base"; then
      echo "DIFFERS: $base" >&2
      status=1
    fi
  done
  if [[ $status == 0 ]]; then
    echo "vendored GraphiQL files are byte-identical to a fresh run"
  fi
  exit $status
fi
echo "wrote $(ls "$dest" | wc -l) files to $dest"
