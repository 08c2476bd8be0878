#!/usr/bin/env bash
# Refresh the JavaScript libraries gcs-web ships (gcs_tools/web/static/vendor/): three.js (3-D view)
# and uPlot (time plots), as their npm packages' built files with their LICENSE. The page loads
# them from the package's static folder only (no CDN: users may be offline). Run by hand when
# updating a version (needs npm and the npm registry); nothing at setup or run time needs npm.
#
#   scripts/vendor-web.sh            # the versions below
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
THREE_VERSION=0.180.0   # the last release with minified module builds (three.module.min.js)
UPLOT_VERSION=1.6.32
dest="$here/gcs_tools/web/static/vendor"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
cd "$work"
npm pack --silent "three@$THREE_VERSION" "uplot@$UPLOT_VERSION" >/dev/null
mkdir three uplot
tar -xzf "three-$THREE_VERSION.tgz" -C three --strip-components=1
tar -xzf "uplot-$UPLOT_VERSION.tgz" -C uplot --strip-components=1
rm -rf "$dest/three" "$dest/uplot"
mkdir -p "$dest/three/addons/controls" "$dest/uplot"
cp three/build/three.module.min.js three/build/three.core.min.js three/LICENSE "$dest/three/"
cp three/examples/jsm/controls/OrbitControls.js "$dest/three/addons/controls/"
cp uplot/dist/uPlot.iife.min.js uplot/dist/uPlot.min.css uplot/LICENSE "$dest/uplot/"
printf 'three %s\nuplot %s\n' "$THREE_VERSION" "$UPLOT_VERSION" > "$dest/VERSIONS"
echo "vendor-web: three $THREE_VERSION, uplot $UPLOT_VERSION in $dest"
