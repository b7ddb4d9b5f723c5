#!/bin/sh
# Runs "$@" as a normal, unprivileged user would: uid and gid 65534 (nobody), no supplementary
# groups, no capabilities. As root, for the integrity suite. The interpreter trajevo-rs embeds lives
# under /root (0700) on this machine: a private mount namespace lays a world-readable tmpfs over /root
# with only the interpreter bound back in. $TMPDIR (the test's) is handed to that user.
set -eu
exec unshare --mount --propagation private -- sh -c '
  set -eu
  if [ -d /root/.pyenv ]; then
    keep=$(mktemp -d /tmp/trajevo-pyenv-XXXXXX)
    mount --bind /root/.pyenv "$keep"
    mount -t tmpfs -o mode=0755 tmpfs /root
    mkdir /root/.pyenv
    mount --bind "$keep" /root/.pyenv
  fi
  if [ -n "${TMPDIR:-}" ]; then chown 65534:65534 "$TMPDIR"; fi
  exec setpriv --reuid=65534 --regid=65534 --clear-groups --inh-caps=-all --bounding-set=-all -- "$@"
' sh "$@"
