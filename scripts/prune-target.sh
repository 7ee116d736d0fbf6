#!/usr/bin/env bash
# Deletes superseded test and bench executables from the shared target
# directory: every clone and every change links new `name-hash` executables
# into deps/ and cargo never removes the old ones (they once filled a 252 GB
# disk). An executable goes when another of its name is more than six hours
# newer; the newest of each name stay (a package's lib and bin tests share a
# name and are linked together), so the current build stays fresh.
set -euo pipefail
target="${CARGO_TARGET_DIR:-$HOME/.cache/mpnet-pour/target}"
keep_s=$((6 * 3600))
# A fresh machine has no target directory yet: nothing to prune.
[ -d "$target" ] || exit 0
for deps in "$target"/debug/deps "$target"/release/deps; do
    [ -d "$deps" ] || continue
    # "mtime name path" of every extension-less executable, by name then newest first.
    find "$deps" -maxdepth 1 -type f -perm -u+x -regextype posix-extended \
        -regex '.*/[A-Za-z0-9_]+-[0-9a-f]{16}' -printf '%T@ %f %p\n' |
        sed -E 's/^([0-9]+)[.0-9]* ([A-Za-z0-9_]+)-[0-9a-f]{16} /\1 \2 /' |
        sort -k2,2 -k1,1nr |
        awk -v keep="$keep_s" '$2 != name { name = $2; newest = $1 } newest - $1 > keep { print $3 }' |
        while IFS= read -r old; do
            if [ -n "${PRUNE_DRY_RUN:-}" ]; then echo "$old"; else rm -f -- "$old" "$old.d"; fi
        done
done
df -h "$target" | tail -1 | awk '{print "target disk: " $4 " free"}' >&2
