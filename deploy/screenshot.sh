#!/usr/bin/env bash
# A picture of the Rerun viewer showing a recording, taken without a display.
#
#   deploy/screenshot.sh RECORDING.rrd OUT.png [WIDTHxHEIGHT]
#
# The viewer runs headless (`rerun --headless`) and renders with Mesa's software Vulkan driver
# (lavapipe), unpacked once into .rerun-home/lavapipe from the Debian packages
# mesa-vulkan-drivers and libvulkan1 (`apt-get download`: nothing is installed system-wide).
# Mesa's GL driver does not work here (the headless viewer panics: "Failed to get render
# context"). The viewer's server is bound to loopback; the screenshot is taken once the whole
# file is loaded (rerun.experimental.ViewerClient), at the recording's last tick.
set -euo pipefail
if [ $# -lt 2 ]; then
    echo "usage: deploy/screenshot.sh RECORDING.rrd OUT.png [WIDTHxHEIGHT]" >&2
    exit 2
fi
rrd="$(realpath "$1")"
png="$(realpath -m "$2")"
size="${3:-1600x900}"
[ -f "$rrd" ] || { echo "no such recording: $rrd" >&2; exit 2; }
. "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"

lvp="$repo_root/.rerun-home/lavapipe"
icd="$lvp/lvp_icd.json"
if [ ! -f "$icd" ]; then
    echo "[screenshot] fetching Mesa lavapipe into $lvp (once)..." >&2
    mkdir -p "$lvp/debs" "$lvp/root"
    (cd "$lvp/debs" && apt-get -o Dir::Cache="$lvp/cache" download mesa-vulkan-drivers libvulkan1 >&2)
    for deb in "$lvp"/debs/*.deb; do dpkg -x "$deb" "$lvp/root"; done
    so="$(find "$lvp/root" -name libvulkan_lvp.so | head -n1)"
    [ -n "$so" ] || { echo "libvulkan_lvp.so not found in the packages" >&2; exit 1; }
    printf '{"file_format_version": "1.0.0", "ICD": {"library_path": "%s", "api_version": "1.3.0"}}\n' \
        "$so" > "$icd"
fi
export VK_ICD_FILENAMES="$icd"
export LD_LIBRARY_PATH="$(dirname "$(find "$lvp/root" -name 'libvulkan.so.1' | head -n1)")${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
exec "$PY" -m operations.screenshot "$rrd" "$png" --size "$size"
