"""``python -m hil.vcan_vm [OPTIONS] [--] COMMAND...``: run COMMAND where vcan0 is up.

On a host whose kernel has a working vcan0 the command simply runs here. Elsewhere (containers,
WSL, kernels without CAN) it runs inside a small Linux VM: QEMU in software emulation (TCG) boots
Debian's kernel with a tiny initramfs built at run time (static busybox plus the kernel's virtio,
9p, overlay and CAN modules), whose ``/init`` creates vcan0, mounts the host's ``/`` read-only over
virtio-9p with a RAM overlay on top, chroots into it, runs COMMAND in the caller's directory and
reports its exit status on the second serial port, which the host reads from a file. The VM has no
network device. Writes inside the VM land in RAM and are discarded. See hil/VCAN_VM.md.

Exit status: COMMAND's; 2 bad usage; 3 cannot run here (the reason is printed); 4 the VM failed
before COMMAND finished; 124 timeout; 130 interrupted.
"""

from __future__ import annotations

import argparse
import bz2
import ctypes
import dataclasses
import gzip
import itertools
import lzma
import os
import re
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from pathlib import Path

PROG = "python -m hil.vcan_vm"
INSTALL_HINT = "install it with: sudo scripts/install-vcan-vm-deps.sh  (or make test-vcan)"

EXIT_USAGE = 2
EXIT_CANNOT_RUN = 3
EXIT_VM_FAILED = 4
EXIT_TIMEOUT = 124
EXIT_INTERRUPTED = 130

QEMU = "qemu-system-x86_64"
VCAN_CHANNEL = "vcan0"
NINEP_TAG = "hostroot"
STATUS_PREFIX = "VCANVM"
TEMP_PREFIX = "vcan-vm-"  # + runner pid + random suffix

# What the guest must load, by module name; their dependencies come from modules.dep.
GUEST_MODULES = ("virtio_pci", "9pnet_virtio", "9p", "overlay", "can-raw", "vcan")

# Environment passed into the VM: these names, every LC_* and any --env NAME. Not
# PYTHONDONTWRITEBYTECODE: in the VM bytecode goes to the RAM overlay, and compiling once per run
# instead of once per process matters where Python runs ~16x slower.
PASSED_ENV = (
    "PATH", "HOME", "LANG", "LANGUAGE", "TZ", "VIRTUAL_ENV", "PYTHONPATH", "PYTHONHASHSEED",
    "PYTHONWARNINGS", "PYTEST_ADDOPTS", "HYPOTHESIS_PROFILE", "CI",
)
BUSYBOX_CANDIDATES = (Path("/bin/busybox"), Path("/usr/bin/busybox"))

IFF_UP = 0x1


class VcanVmError(Exception):
    """The VM cannot run here; the message says why and what to do."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class VmConfig:
    """How to run the command: limits and VM size."""

    command: tuple[str, ...]
    timeout_s: float = 900.0
    memory_mib: int = 512
    cpus: int = 2
    kernel_version: str | None = None
    force_vm: bool = False
    check: bool = False
    extra_env: tuple[str, ...] = ()
    cache_dir: Path = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "force-bench"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Kernel:
    """A kernel image and its modules directory."""

    version: str
    image: Path
    modules_dir: Path


# --------------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__.splitlines()[0],
        epilog="Options after COMMAND's first word belong to COMMAND.")
    parser.add_argument("--timeout", type=float, default=VmConfig.timeout_s, metavar="S",
                        help="overall time limit in seconds, boot included (default %(default)s)")
    parser.add_argument("--memory", type=int, default=VmConfig.memory_mib, metavar="MIB",
                        help="VM memory in MiB, the RAM overlay included (default %(default)s)")
    parser.add_argument("--cpus", type=int, default=VmConfig.cpus,
                        help="VM CPUs (default %(default)s)")
    parser.add_argument("--kernel-version", metavar="VERSION",
                        help="kernel in /boot to boot (default: the newest one with vcan)")
    parser.add_argument("--force-vm", action="store_true",
                        help="use the VM even when this host has a working vcan0")
    parser.add_argument("--check", action="store_true",
                        help="only say whether COMMANDs can run (natively or in the VM): exit 0 "
                             "if so, else 3 with the reasons; no COMMAND needed")
    parser.add_argument("--env", action="append", default=[], metavar="NAME",
                        help="also pass environment variable NAME into the VM (repeatable)")
    parser.add_argument("command", nargs=argparse.REMAINDER, help="the command to run")
    return parser


def parse_args(argv: list[str]) -> VmConfig:
    """Parse the command line; ``SystemExit(2)`` with a message on bad usage."""
    parser = build_parser()
    args = parser.parse_args(argv)
    command = list(args.command)
    if command[:1] == ["--"]:
        command = command[1:]
    if not command and not args.check:
        parser.error("no COMMAND given")
    if args.timeout <= 0:
        parser.error("--timeout must be positive")
    if args.memory < 128:
        parser.error("--memory must be at least 128 MiB")
    if args.cpus < 1:
        parser.error("--cpus must be at least 1")
    return VmConfig(command=tuple(command), timeout_s=args.timeout, memory_mib=args.memory,
                    cpus=args.cpus, kernel_version=args.kernel_version, force_vm=args.force_vm,
                    extra_env=tuple(args.env), check=args.check)


# --------------------------------------------------------------------------- host vcan0


def host_vcan_problem(channel: str = VCAN_CHANNEL, sys_class_net: Path = Path("/sys/class/net")
                      ) -> str | None:
    """Why a python-can socketcan bus cannot be used on ``channel`` here, or None if it can."""
    flags_file = sys_class_net / channel / "flags"
    if not (sys_class_net / channel).exists():
        return (f"no {channel} network interface ({sys_class_net / channel} is absent): "
                f"`make vcan` creates it where the kernel has vcan, `make test-vcan` runs in a VM")
    try:
        flags = int(flags_file.read_text().strip(), 16)
    except (OSError, ValueError) as exc:
        return f"cannot read {flags_file}: {exc}"
    if not flags & IFF_UP:
        return f"{channel} exists but is down: ip link set up {channel}"
    try:
        import can
    except ImportError as exc:
        return f"python-can is not importable: {exc}"
    try:
        with can.Bus(interface="socketcan", channel=channel):
            pass
    except (can.CanError, OSError) as exc:
        return f"python-can cannot open socketcan:{channel}: {exc}"
    return None


# --------------------------------------------------------------------------- prerequisites


def is_static_elf(data: bytes) -> bool:
    """True for an ELF64 executable without a program interpreter (PT_INTERP)."""
    if data[:4] != b"\x7fELF" or data[4] != 2:
        return False
    endian = "<" if data[5] == 1 else ">"
    phoff, = struct.unpack_from(endian + "Q", data, 0x20)
    phentsize, phnum = struct.unpack_from(endian + "HH", data, 0x36)
    for i in range(phnum):
        p_type, = struct.unpack_from(endian + "I", data, phoff + i * phentsize)
        if p_type == 3:  # PT_INTERP: dynamically linked
            return False
    return True


def _version_key(version: str) -> list:
    return [(0, int(part), "") if part.isdigit() else (1, 0, part)
            for part in re.split(r"(\d+)", version) if part]


def find_kernel(boot_dir: Path = Path("/boot"), modules_root: Path = Path("/lib/modules"),
                version: str | None = None) -> Kernel:
    """The newest readable kernel in ``boot_dir`` whose modules include vcan (or ``version``)."""
    images = sorted(boot_dir.glob("vmlinuz-*"), key=lambda p: _version_key(p.name), reverse=True)
    if version is not None:
        images = [p for p in images if p.name == f"vmlinuz-{version}"]
        if not images:
            raise VcanVmError(f"no kernel image {boot_dir}/vmlinuz-{version}")
    if not images:
        raise VcanVmError(f"no kernel image (no {boot_dir}/vmlinuz-*); "
                          f"the VM needs Debian's linux-image-amd64: {INSTALL_HINT}")
    rejected = []
    for image in images:
        kver = image.name.removeprefix("vmlinuz-")
        modules_dir = modules_root / kver
        dep = modules_dir / "modules.dep"
        if not dep.is_file():
            rejected.append(f"{image.name}: no {dep}")
            continue
        if not re.search(r"(^|/)vcan\.ko", dep.read_text(), re.MULTILINE):
            rejected.append(f"{image.name}: its modules have no vcan (a cloud kernel?)")
            continue
        if not os.access(image, os.R_OK):
            rejected.append(f"{image.name}: not readable by this user (run as root, or "
                            f"make it readable: chmod a+r {image})")
            continue
        return Kernel(version=kver, image=image, modules_dir=modules_dir)
    raise VcanVmError("no kernel image with the vcan module: " + "; ".join(rejected)
                      + f"; the VM needs Debian's linux-image-amd64: {INSTALL_HINT}")


def find_busybox(candidates: tuple[Path, ...] = BUSYBOX_CANDIDATES) -> Path:
    """A statically linked busybox (the initramfs has no C library)."""
    dynamic = []
    for path in candidates:
        if path.is_file():
            with path.open("rb") as f:
                head = f.read(64 * 1024)
            if is_static_elf(head):
                return path
            dynamic.append(str(path))
    if dynamic:
        raise VcanVmError(f"{', '.join(dynamic)} is dynamically linked; the VM's initramfs "
                          f"needs busybox-static: {INSTALL_HINT}")
    raise VcanVmError(f"no busybox ({', '.join(map(str, candidates))}); the VM's initramfs "
                      f"needs busybox-static: {INSTALL_HINT}")


def vm_prerequisites(*, search_path: str | None = None, boot_dir: Path = Path("/boot"),
                     modules_root: Path = Path("/lib/modules"), kernel_version: str | None = None,
                     busybox_candidates: tuple[Path, ...] = BUSYBOX_CANDIDATES
                     ) -> tuple[str, Kernel, Path]:
    """QEMU, kernel and busybox, or VcanVmError listing every reason the VM cannot run."""
    problems = []
    qemu = shutil.which(QEMU, path=search_path)
    if qemu is None:
        problems.append(f"{QEMU} not found on PATH; it is in Debian's qemu-system-x86: "
                        f"{INSTALL_HINT}")
    kernel = busybox = None
    try:
        kernel = find_kernel(boot_dir, modules_root, kernel_version)
    except VcanVmError as exc:
        problems.append(str(exc))
    try:
        busybox = find_busybox(busybox_candidates)
    except VcanVmError as exc:
        problems.append(str(exc))
    if problems:
        raise VcanVmError("cannot run the SocketCAN VM:\n  - " + "\n  - ".join(problems))
    return qemu, kernel, busybox


# --------------------------------------------------------------------------- kernel image


# The kernel's payload is one compressed stream followed by its 4-byte uncompressed size, so each
# decompressor must stop at the end of the stream and ignore what follows.
_MAGICS = (
    (b"\xfd7zXZ\x00", "xz", lambda: lzma.LZMADecompressor(format=lzma.FORMAT_XZ)),
    (b"\x1f\x8b", "gzip", lambda: zlib.decompressobj(wbits=31)),
    (b"BZh", "bzip2", bz2.BZ2Decompressor),
    (b"\x5d\x00\x00", "lzma", lambda: lzma.LZMADecompressor(format=lzma.FORMAT_ALONE)),
)


def extract_vmlinux(bzimage: bytes) -> bytes:
    """The uncompressed ELF kernel inside a bzImage (boot protocol >= 2.08), or VcanVmError."""
    if bzimage[0x202:0x206] != b"HdrS":
        raise VcanVmError("not a bzImage (no HdrS header)")
    protocol, = struct.unpack_from("<H", bzimage, 0x206)
    if protocol < 0x208:
        raise VcanVmError(f"boot protocol {protocol:#x} < 2.08 has no payload fields")
    setup_sects = bzimage[0x1F1] or 4
    payload_offset, payload_length = struct.unpack_from("<II", bzimage, 0x248)
    start = (setup_sects + 1) * 512 + payload_offset
    payload = bzimage[start:start + payload_length]
    for magic, name, decompressor in _MAGICS:
        if payload.startswith(magic):
            try:
                elf = decompressor().decompress(payload)
            except (lzma.LZMAError, zlib.error, OSError, EOFError, ValueError) as exc:
                raise VcanVmError(f"cannot decompress the {name} kernel payload: {exc}") from exc
            break
    else:
        raise VcanVmError(f"kernel payload compressed in a format Python cannot read "
                          f"(starts {payload[:4].hex()}, zstd or lz4?)")
    if elf[:4] != b"\x7fELF":
        raise VcanVmError("the kernel payload is not an ELF image")
    return elf


def has_pvh_note(elf: bytes) -> bool:
    """True if the ELF kernel carries the PVH entry note (Xen note 18) that lets QEMU boot it."""
    if elf[:4] != b"\x7fELF" or elf[4] != 2:
        return False
    phoff, = struct.unpack_from("<Q", elf, 0x20)
    phentsize, phnum = struct.unpack_from("<HH", elf, 0x36)
    for i in range(phnum):
        base = phoff + i * phentsize
        p_type, = struct.unpack_from("<I", elf, base)
        if p_type != 4:  # PT_NOTE
            continue
        offset, = struct.unpack_from("<Q", elf, base + 0x08)
        size, = struct.unpack_from("<Q", elf, base + 0x20)
        pos, end = offset, offset + size
        while pos + 12 <= end:
            namesz, descsz, ntype = struct.unpack_from("<III", elf, pos)
            name = elf[pos + 12:pos + 12 + namesz].rstrip(b"\0")
            if name == b"Xen" and ntype == 18:
                return True
            pos += 12 + (namesz + 3) // 4 * 4 + (descsz + 3) // 4 * 4
    return False


def bootable_kernel(kernel: Kernel, cache_dir: Path) -> tuple[Path, str]:
    """The kernel to give QEMU and how: the cached uncompressed vmlinux (PVH entry, ~2x faster
    under TCG) when it can be extracted, else the compressed image itself."""
    stat = kernel.image.stat()
    cached = cache_dir / f"vmlinux-{kernel.version}-{stat.st_size}-{stat.st_mtime_ns}"
    if cached.is_file():
        return cached, "uncompressed vmlinux, PVH entry (cached)"
    try:
        elf = extract_vmlinux(kernel.image.read_bytes())
    except VcanVmError as exc:
        return kernel.image, f"compressed image ({exc})"
    if not has_pvh_note(elf):
        return kernel.image, "compressed image (the vmlinux has no PVH entry note)"
    try:
        cache_dir.mkdir(parents=True, exist_ok=True)
        for stale in cache_dir.glob(f"vmlinux-{kernel.version}-*"):
            stale.unlink()
        partial = cached.with_suffix(f".partial-{os.getpid()}")
        partial.write_bytes(elf)
        partial.replace(cached)
    except OSError as exc:
        return kernel.image, f"compressed image (cannot cache the vmlinux in {cache_dir}: {exc})"
    return cached, f"uncompressed vmlinux, PVH entry (extracted to {cached})"


# --------------------------------------------------------------------------- initramfs


def module_load_order(modules_dep: str, wanted: tuple[str, ...], builtin: str = "") -> list[str]:
    """Module paths (relative to the modules dir) in an order that loads each after its
    dependencies, as modprobe does from ``modules.dep``; built-in modules are left out."""
    deps: dict[str, list[str]] = {}
    by_name: dict[str, str] = {}
    for line in modules_dep.splitlines():
        if ":" not in line:
            continue
        path, _, rest = line.partition(":")
        deps[path] = rest.split()
        by_name[_module_name(path)] = path
    builtin_names = {_module_name(p) for p in builtin.split()}
    order: list[str] = []
    for name in wanted:
        key = name.replace("-", "_")
        if key in builtin_names:
            continue
        if key not in by_name:
            raise VcanVmError(f"the kernel has no module {name} (not in modules.dep)")
        path = by_name[key]
        for needed in [*reversed(deps[path]), path]:
            if needed not in order:
                order.append(needed)
    return order


def _module_name(path: str) -> str:
    return re.sub(r"\.ko(\.\w+)?$", "", path.rsplit("/", 1)[-1]).replace("-", "_")


def read_module(path: Path) -> bytes:
    """A module's ELF bytes, decompressed if the distribution compresses modules."""
    data = path.read_bytes()
    if path.suffix == ".xz":
        return lzma.decompress(data)
    if path.suffix == ".gz":
        return gzip.decompress(data)
    if path.suffix == ".zst":
        raise VcanVmError(f"{path} is zstd-compressed, which Python 3.11 cannot read")
    return data


@dataclasses.dataclass(frozen=True, kw_only=True)
class CpioEntry:
    """One member of a newc cpio archive."""

    name: str
    mode: int
    data: bytes = b""
    rdev: tuple[int, int] = (0, 0)


def newc_archive(entries: list[CpioEntry]) -> bytes:
    """A cpio archive in the "newc" format the kernel unpacks as its initramfs."""
    out = bytearray()

    def pad4() -> None:
        out.extend(b"\0" * (-len(out) % 4))

    for ino, entry in enumerate([*entries, CpioEntry(name="TRAILER!!!", mode=0)], start=1):
        name = entry.name.encode() + b"\0"
        fields = (ino, entry.mode, 0, 0, 1, 0, len(entry.data), 0, 0, *entry.rdev, len(name), 0)
        out.extend(b"070701" + b"".join(b"%08X" % f for f in fields))
        out.extend(name)
        pad4()
        out.extend(entry.data)
        pad4()
    return bytes(out)


def init_script(module_files: list[str]) -> str:
    """The guest's /init (busybox sh): modules, vcan0, root overlay, chroot, status, power off.

    ``module_files`` are the names under /modules in load order. Progress and the exit status go
    to ttyS1 as ``VCANVM UPTIME stage NAME``, ``VCANVM UPTIME fail WHAT`` and
    ``VCANVM UPTIME exit N``, UPTIME being the guest's /proc/uptime in seconds.
    """
    insmods = "\n".join(f'insmod /modules/{m} || fail "insmod {m}"' for m in module_files)
    return f"""#!/bin/busybox sh
/bin/busybox --install -s /bin
export PATH=/bin
mount -t devtmpfs devtmpfs /dev
mount -t proc proc /proc
mount -t sysfs sysfs /sys
# Only the command keeps the console open, so that its last close waits for the output to drain.
exec </dev/null >/dev/null 2>&1
report() {{ read -r up idle </proc/uptime; echo "{STATUS_PREFIX} $up $*" >/dev/ttyS1; }}
say() {{ echo "vcan_vm guest: $*" >/dev/ttyS0; }}
fail() {{ say "failed: $*"; report "fail $*"; poweroff -f; }}
report "stage modules"
{insmods}
report "stage vcan"
ip link set up lo || fail "ip link set up lo"
ip link add dev {VCAN_CHANNEL} type vcan || fail "ip link add dev {VCAN_CHANNEL} type vcan"
ip link set up {VCAN_CHANNEL} || fail "ip link set up {VCAN_CHANNEL}"
report "stage mount"
mount -t 9p -o ro,trans=virtio,version=9p2000.L,cache=loose,msize=512000 {NINEP_TAG} /mnt/lower \\
    || fail "mount the host's / over virtio-9p"
mount -t tmpfs -o mode=0755 tmpfs /mnt/rw || fail "mount tmpfs for the overlay"
mkdir -p /mnt/rw/upper /mnt/rw/work
mount -t overlay -o lowerdir=/mnt/lower,upperdir=/mnt/rw/upper,workdir=/mnt/rw/work overlay \\
    /newroot || fail "mount the overlay root"
# /tmp stays the overlay's (host files visible, writes in RAM): the caller may work in /tmp.
for d in proc sys dev tmp run; do mkdir -p /newroot/$d; done
mount -t proc proc /newroot/proc
mount -t sysfs sysfs /newroot/sys
mount -t devtmpfs devtmpfs /newroot/dev
mkdir -p /newroot/dev/pts /newroot/dev/shm
mount -t devpts devpts /newroot/dev/pts
mount -t tmpfs -o mode=1777 tmpfs /newroot/dev/shm
mount -t tmpfs -o mode=0755 tmpfs /newroot/run
cp /command.sh /newroot/run/vcan-vm-command.sh || fail "copy the command script"
report "stage run"
env -i chroot /newroot /bin/sh /run/vcan-vm-command.sh </dev/null >/dev/ttyS0 2>&1
report "exit $?"
poweroff -f
"""


def guest_environment(environ: dict[str, str], extra: tuple[str, ...] = (),
                      console_is_tty: bool = False) -> dict[str, str]:
    """The environment the command gets in the VM: the passed names that are set, LC_*, a few
    fixed ones."""
    env = {k: v for k, v in environ.items()
           if k in PASSED_ENV or k in extra or k.startswith("LC_")}
    env.setdefault("PATH", "/usr/local/bin:/usr/bin:/bin:/usr/sbin:/sbin")
    env.setdefault("HOME", "/root")
    env["TERM"] = environ.get("TERM", "dumb") if console_is_tty else "dumb"
    if not console_is_tty:
        env["NO_COLOR"] = "1"
    env["VCAN_VM"] = "1"
    return env


def command_script(command: tuple[str, ...], cwd: str, env: dict[str, str]) -> str:
    """The POSIX sh script the guest runs in the chroot: environment, directory, command."""
    exports = "".join(f"export {k}={shlex.quote(v)}\n" for k, v in sorted(env.items())
                      if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", k))
    return (f"{exports}cd {shlex.quote(cwd)} || exit 126\n"
            f"exec {shlex.join(command)}\n")


def build_initramfs(*, busybox: Path, kernel: Kernel, command: str) -> bytes:
    """The initramfs: /init, static busybox, the modules in load order and the command script."""
    builtin_file = kernel.modules_dir / "modules.builtin"
    order = module_load_order((kernel.modules_dir / "modules.dep").read_text(), GUEST_MODULES,
                              builtin_file.read_text() if builtin_file.is_file() else "")
    module_files = [f"{i:02d}-{_module_name(p)}.ko" for i, p in enumerate(order)]
    entries = [CpioEntry(name=d, mode=0o040755)
               for d in ("bin", "dev", "proc", "sys", "mnt", "mnt/lower", "mnt/rw", "newroot",
                         "modules")]
    entries.append(CpioEntry(name="dev/console", mode=0o020600, rdev=(5, 1)))
    entries.append(CpioEntry(name="bin/busybox", mode=0o100755, data=busybox.read_bytes()))
    entries.append(CpioEntry(name="init", mode=0o100755, data=init_script(module_files).encode()))
    entries.append(CpioEntry(name="command.sh", mode=0o100644, data=command.encode()))
    for name, path in zip(module_files, order):
        entries.append(CpioEntry(name=f"modules/{name}", mode=0o100644,
                                 data=read_module(kernel.modules_dir / path)))
    return newc_archive(entries)


# --------------------------------------------------------------------------- QEMU


def qemu_command(*, qemu: str, kernel: Path, initrd: Path, status_file: Path, memory_mib: int,
                 cpus: int) -> list[str]:
    """QEMU's command line: TCG, no network, host / shared read-only.

    ttyS0 (stdio) carries only the command's output; ttyS1 (``status_file``) the kernel's console
    and the init's status lines.
    """
    return [
        qemu, "-nodefaults", "-no-user-config", "-no-reboot",
        "-accel", "tcg,thread=multi", "-cpu", "max", "-smp", str(cpus), "-m", f"{memory_mib}M",
        "-display", "none", "-monitor", "none", "-nic", "none",
        "-chardev", "stdio,id=console,signal=off", "-serial", "chardev:console",
        "-chardev", f"file,id=status,path={status_file}", "-serial", "chardev:status",
        "-fsdev", f"local,id={NINEP_TAG},path=/,security_model=none,readonly=on,multidevs=remap",
        "-device", f"virtio-9p-pci,fsdev={NINEP_TAG},mount_tag={NINEP_TAG}",
        "-kernel", str(kernel), "-initrd", str(initrd),
        "-append", "console=ttyS1 quiet panic=-1 random.trust_cpu=on rdinit=/init",
    ]


@dataclasses.dataclass(frozen=True, kw_only=True)
class GuestStatus:
    """What the guest reported on its status port; times are guest uptimes in s."""

    exit_status: int | None
    last_stage: str | None
    failure: str | None
    stage_uptimes: dict[str, float]
    exit_uptime: float | None


def parse_status(text: str) -> GuestStatus:
    """Read ``VCANVM UPTIME stage|fail|exit ...`` lines (carriage returns and noise ignored)."""
    exit_status = last_stage = failure = exit_uptime = None
    stage_uptimes: dict[str, float] = {}
    for line in text.replace("\r", "\n").splitlines():
        match = re.fullmatch(STATUS_PREFIX + r" (\d+\.\d+) (stage|fail|exit) (.*)", line.strip())
        if match is None:
            continue
        uptime, kind, value = float(match[1]), match[2], match[3]
        if kind == "stage":
            last_stage = value
            stage_uptimes[value] = uptime
        elif kind == "fail":
            failure = value
        elif value.isdigit():
            exit_status, exit_uptime = int(value), uptime
    return GuestStatus(exit_status=exit_status, last_stage=last_stage, failure=failure,
                       stage_uptimes=stage_uptimes, exit_uptime=exit_uptime)


def _die_with_parent() -> None:
    """In the child before exec: get SIGKILL if the runner itself dies (Linux prctl)."""
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def forward_console(stream, out) -> None:
    """Copy the guest console to ``out``, turning the tty's CR LF back into LF. Keeps draining
    when ``out`` breaks (``| head``), so that the guest never blocks on its console."""
    held_cr = b""
    for chunk in itertools.chain(iter(lambda: stream.read1(65536), b""), [None]):
        if chunk is None:
            text = held_cr
        else:
            chunk = held_cr + chunk
            held_cr = b"\r" if chunk.endswith(b"\r") else b""
            text = chunk[:len(chunk) - len(held_cr)].replace(b"\r\n", b"\n")
        if out is not None:
            try:
                out.write(text)
                out.flush()
            except OSError:
                out = None


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=3)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def _say(message: str) -> None:
    print(f"vcan_vm: {message}", file=sys.stderr, flush=True)


def timing_summary(status: GuestStatus, started: float, command_started: float | None,
                   finished: float) -> str:
    """One line of figures: host-side boot-to-command and total, guest-side stage uptimes."""
    parts = []
    if command_started is not None:
        parts.append(f"launch to command {command_started - started:.1f} s")
    parts.append(f"{finished - started:.1f} s in all")
    guest = [f"{name} at {t:.2f} s" for name, t in status.stage_uptimes.items()]
    if status.exit_uptime is not None:
        guest.append(f"exit at {status.exit_uptime:.2f} s")
    if guest:
        parts.append("guest uptime: " + ", ".join(guest))
    return "; ".join(parts)


def remove_stale_temp_dirs(temp_root: Path) -> list[Path]:
    """Remove the temp dirs of runners that died without cleaning up (SIGKILL); return them."""
    removed = []
    for path in temp_root.glob(f"{TEMP_PREFIX}*-*"):
        pid = path.name.removeprefix(TEMP_PREFIX).split("-", 1)[0]
        if pid.isdigit() and not Path(f"/proc/{pid}").exists() and path.is_dir():
            shutil.rmtree(path, ignore_errors=True)
            removed.append(path)
    return removed


def run_in_vm(config: VmConfig) -> int:
    """Boot the VM, run the command in it, return its exit status."""
    started = time.monotonic()
    qemu, kernel, busybox = vm_prerequisites(kernel_version=config.kernel_version)
    boot_image, how = bootable_kernel(kernel, config.cache_dir)
    env = guest_environment(dict(os.environ), config.extra_env, sys.stdout.isatty())
    remove_stale_temp_dirs(Path(tempfile.gettempdir()))
    with tempfile.TemporaryDirectory(prefix=f"{TEMP_PREFIX}{os.getpid()}-") as tmp:
        initrd = Path(tmp) / "initramfs.cpio"
        status_file = Path(tmp) / "status"
        initrd.write_bytes(build_initramfs(busybox=busybox, kernel=kernel,
                                           command=command_script(config.command, os.getcwd(),
                                                                  env)))
        status_file.touch()
        _say(f"booting Linux {kernel.version} ({how}) under QEMU TCG, {config.cpus} CPUs, "
             f"{config.memory_mib} MiB, no network; host / read-only with a RAM overlay")
        proc = subprocess.Popen(
            qemu_command(qemu=qemu, kernel=boot_image, initrd=initrd, status_file=status_file,
                         memory_mib=config.memory_mib, cpus=config.cpus),
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, start_new_session=True,
            preexec_fn=_die_with_parent)
        forwarder = threading.Thread(target=forward_console,
                                     args=(proc.stdout, sys.stdout.buffer), daemon=True)
        forwarder.start()
        command_started = None
        try:
            while proc.poll() is None:
                if time.monotonic() - started > config.timeout_s:
                    _stop(proc)
                    _say(f"timed out after {config.timeout_s:g} s; the VM was stopped")
                    return EXIT_TIMEOUT
                if command_started is None and " stage run" in status_file.read_text():
                    command_started = time.monotonic()
                    _say(f"vcan0 up; command started {command_started - started:.1f} s "
                         f"after launch")
                time.sleep(0.05)
        finally:
            _stop(proc)
            forwarder.join(timeout=2)
            proc.stdout.close()
        finished = time.monotonic()
        status_text = status_file.read_text(errors="replace")
        status = parse_status(status_text)
        guest_log = "\n".join(status_text.replace("\r", "").splitlines()[-30:])
    if status.exit_status is None:
        reason = status.failure or f"the guest stopped during stage {status.last_stage!r}"
        _say(f"the VM failed before the command finished: {reason} (qemu exit {proc.returncode})"
             f"; the guest's console said:\n{guest_log}")
        return EXIT_VM_FAILED
    timing = timing_summary(status, started, command_started, finished)
    _say(f"exit status {status.exit_status}; {timing}")
    return status.exit_status


def run_natively(config: VmConfig) -> int:
    """Run the command on this host, within the same time limit."""
    proc = subprocess.Popen(config.command)
    try:
        return proc.wait(timeout=config.timeout_s)
    except subprocess.TimeoutExpired:
        _say(f"timed out after {config.timeout_s:g} s")
        return EXIT_TIMEOUT
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    config = parse_args(sys.argv[1:] if argv is None else argv)
    previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        if not config.force_vm and host_vcan_problem() is None:
            _say(f"{VCAN_CHANNEL} is up on this host and python-can opens it: no VM needed"
                 + ("" if config.check else ", running natively"))
            return 0 if config.check else run_natively(config)
        if config.check:
            qemu, kernel, busybox = vm_prerequisites(kernel_version=config.kernel_version)
            _say(f"the VM can run: {qemu}, Linux {kernel.version} ({kernel.image}), {busybox}")
            return 0
        return run_in_vm(config)
    except VcanVmError as exc:
        _say(str(exc))
        return EXIT_CANNOT_RUN
    except FileNotFoundError as exc:
        _say(f"cannot run {exc.filename}: {exc.strerror}")
        return EXIT_CANNOT_RUN
    except KeyboardInterrupt:
        _say("interrupted; everything stopped and cleaned up")
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)


if __name__ == "__main__":
    sys.exit(main())
