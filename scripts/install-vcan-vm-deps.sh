#!/usr/bin/env bash
# Install the Debian packages that `python -m hil.vcan_vm` needs to boot its SocketCAN VM:
#   qemu-system-x86   QEMU (software emulation; no KVM needed)
#   linux-image-amd64 a kernel that ships the vcan, can, can-raw, 9p and overlay modules
#                     (Debian's cloud kernel, linux-image-cloud-amd64, has no CAN at all)
#   busybox-static    the VM's /init and its tools (a static binary: the initramfs has no libc)
#   kmod              modprobe, for `make vcan` on a host whose kernel has vcan
# Idempotent: does nothing when all are installed. Needs root (apt-get) only when one is missing.
set -euo pipefail

PACKAGES=(qemu-system-x86 linux-image-amd64 busybox-static kmod)

missing=()
for package in "${PACKAGES[@]}"; do
    status=$(dpkg-query -W -f='${Status}' "$package" 2>/dev/null || true)
    [[ $status == "install ok installed" ]] || missing+=("$package")
done

if [[ ${#missing[@]} -eq 0 ]]; then
    echo "install-vcan-vm-deps: already installed: ${PACKAGES[*]}"
    exit 0
fi

if ! command -v apt-get >/dev/null; then
    echo "install-vcan-vm-deps: no apt-get here (not Debian/Ubuntu): install QEMU, a kernel with" \
         "the vcan module and a static busybox yourself; missing: ${missing[*]}" >&2
    exit 1
fi

if [[ $(id -u) -ne 0 ]]; then
    echo "install-vcan-vm-deps: needs root to install ${missing[*]}:" \
         "run  sudo $0" >&2
    exit 1
fi

echo "install-vcan-vm-deps: installing ${missing[*]} (about 470 MB, about a minute)"
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends "${missing[@]}"
echo "install-vcan-vm-deps: done"
