"""The SocketCAN VM runner's pure parts: command line, diagnostics, initramfs, kernel image.

No VM is booted here (that is ``make test-vcan``); fake PATHs, /boot and /lib/modules trees stand
in for the host.
"""

from __future__ import annotations

import gzip
import io
import lzma
import os
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import pytest

from hil import vcan_vm
from hil.vcan_vm import (
    CpioEntry, GuestStatus, Kernel, VcanVmError, command_script, extract_vmlinux, find_busybox,
    find_kernel, guest_environment, has_pvh_note, host_vcan_problem, init_script, is_static_elf,
    module_load_order, newc_archive, parse_args, parse_status, qemu_command, vm_prerequisites,
)

INSTALL_SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "install-vcan-vm-deps.sh"

# An excerpt of Debian 6.1's modules.dep, as the kernel package ships it.
MODULES_DEP = """\
kernel/fs/netfs/netfs.ko:
kernel/fs/fscache/fscache.ko: kernel/fs/netfs/netfs.ko
kernel/fs/overlayfs/overlay.ko:
kernel/fs/9p/9p.ko: kernel/net/9p/9pnet.ko kernel/fs/fscache/fscache.ko kernel/fs/netfs/netfs.ko
kernel/drivers/virtio/virtio.ko: kernel/drivers/virtio/virtio_ring.ko
kernel/drivers/virtio/virtio_ring.ko:
kernel/drivers/virtio/virtio_pci_modern_dev.ko:
kernel/drivers/virtio/virtio_pci_legacy_dev.ko:
kernel/drivers/virtio/virtio_pci.ko: kernel/drivers/virtio/virtio_pci_legacy_dev.ko \
kernel/drivers/virtio/virtio_pci_modern_dev.ko kernel/drivers/virtio/virtio.ko \
kernel/drivers/virtio/virtio_ring.ko
kernel/drivers/net/can/dev/can-dev.ko:
kernel/drivers/net/can/vcan.ko: kernel/drivers/net/can/dev/can-dev.ko
kernel/net/can/can.ko:
kernel/net/can/can-raw.ko: kernel/net/can/can.ko
kernel/net/9p/9pnet.ko:
kernel/net/9p/9pnet_virtio.ko: kernel/net/9p/9pnet.ko kernel/drivers/virtio/virtio.ko \
kernel/drivers/virtio/virtio_ring.ko
"""


def elf64(*, interpreter: bool = False, notes: bytes | None = None) -> bytes:
    """A minimal little-endian ELF64 image: header, program headers, optional PT_NOTE data."""
    phdrs = []
    body = b""
    body_offset = 64 + 56 * 2
    if interpreter:
        phdrs.append(struct.pack("<IIQQQQQQ", 3, 4, body_offset, 0, 0, 11, 11, 1))
        body += b"/lib/ld.so\0"
    if notes is not None:
        phdrs.append(struct.pack("<IIQQQQQQ", 4, 4, body_offset + len(body), 0, 0, len(notes),
                                 len(notes), 4))
        body += notes
    header = (b"\x7fELF\x02\x01\x01" + bytes(9)
              + struct.pack("<HHIQQQIHHHHHH", 2, 0x3E, 1, 0, 64, 0, 0, 64, 56, len(phdrs), 0, 0, 0))
    return header + b"".join(phdrs).ljust(56 * 2, b"\0") + body


def elf_note(name: bytes, note_type: int, desc: bytes) -> bytes:
    pad = lambda b: b + b"\0" * (-len(b) % 4)  # noqa: E731
    return struct.pack("<III", len(name) + 1, len(desc), note_type) + pad(name + b"\0") + pad(desc)


def bzimage(payload: bytes, *, setup_sects: int = 4, payload_offset: int = 0x100) -> bytes:
    """A fake bzImage: a boot-protocol 2.15 header pointing at ``payload``."""
    image = bytearray((setup_sects + 1) * 512 + payload_offset)
    image[0x1F1] = setup_sects
    image[0x202:0x206] = b"HdrS"
    struct.pack_into("<H", image, 0x206, 0x20F)
    struct.pack_into("<II", image, 0x248, payload_offset, len(payload))
    return bytes(image) + payload


def fake_host(tmp_path: Path, *, qemu: bool = True, vcan: bool = True, static: bool = True,
              versions: tuple[str, ...] = ("6.1.0-58-amd64",)) -> dict:
    """A PATH directory, /boot, /lib/modules and a busybox, as vm_prerequisites reads them."""
    bin_dir, boot, modules = tmp_path / "bin", tmp_path / "boot", tmp_path / "modules"
    for d in (bin_dir, boot, modules):
        d.mkdir()
    if qemu:
        exe = bin_dir / "qemu-system-x86_64"
        exe.write_text("#!/bin/sh\n")
        exe.chmod(0o755)
    for version in versions:
        (boot / f"vmlinuz-{version}").write_bytes(b"kernel")
        (modules / version).mkdir()
        dep = MODULES_DEP if vcan else MODULES_DEP.replace("vcan.ko", "vxcan.ko")
        (modules / version / "modules.dep").write_text(dep)
    busybox = tmp_path / "busybox"
    busybox.write_bytes(elf64(interpreter=not static))
    return dict(search_path=str(bin_dir), boot_dir=boot, modules_root=modules,
                busybox_candidates=(busybox,))


# --------------------------------------------------------------------------- command line


def test_the_command_follows_a_double_dash():
    config = parse_args(["--", "pytest", "-m", "socketcan"])
    assert config.command == ("pytest", "-m", "socketcan")
    assert (config.timeout_s, config.memory_mib, config.cpus, config.force_vm) == (
        900.0, 512, 2, False)


def test_options_after_the_command_belong_to_the_command():
    config = parse_args(["--timeout", "30", "--cpus", "1", "--env", "FOO",
                         "python", "-m", "pytest", "--timeout", "5"])
    assert (config.timeout_s, config.cpus, config.extra_env) == (30.0, 1, ("FOO",))
    assert config.command == ("python", "-m", "pytest", "--timeout", "5")


@pytest.mark.parametrize(("argv", "complaint"), [
    ([], "no COMMAND"),
    (["--"], "no COMMAND"),
    (["--timeout", "0", "true"], "--timeout"),
    (["--memory", "64", "true"], "--memory"),
])
def test_bad_usage_exits_2_and_says_why(argv, complaint, capsys):
    with pytest.raises(SystemExit) as exc:
        parse_args(argv)
    assert exc.value.code == 2
    assert complaint in capsys.readouterr().err


# --------------------------------------------------------------------------- diagnostics


def test_everything_missing_is_listed_with_the_install_step(tmp_path):
    host = fake_host(tmp_path, qemu=False, versions=())
    host["busybox_candidates"] = (tmp_path / "no-busybox",)
    with pytest.raises(VcanVmError) as exc:
        vm_prerequisites(**host)
    message = str(exc.value)
    assert "qemu-system-x86_64 not found on PATH" in message
    assert "no kernel image" in message
    assert "busybox-static" in message
    assert "scripts/install-vcan-vm-deps.sh" in message


def test_a_complete_host_yields_qemu_kernel_and_busybox(tmp_path):
    host = fake_host(tmp_path)
    qemu, kernel, busybox = vm_prerequisites(**host)
    assert qemu == str(tmp_path / "bin" / "qemu-system-x86_64")
    assert kernel == Kernel(version="6.1.0-58-amd64",
                            image=tmp_path / "boot/vmlinuz-6.1.0-58-amd64",
                            modules_dir=tmp_path / "modules/6.1.0-58-amd64")
    assert busybox == tmp_path / "busybox"


def test_a_kernel_without_vcan_is_named_as_such(tmp_path):
    host = fake_host(tmp_path, vcan=False, versions=("6.1.0-58-cloud-amd64",))
    with pytest.raises(VcanVmError, match=r"vmlinuz-6.1.0-58-cloud-amd64: its modules have no "
                                          r"vcan \(a cloud kernel\?\)"):
        vm_prerequisites(**host)


def test_the_newest_kernel_is_taken_in_numeric_order(tmp_path):
    host = fake_host(tmp_path, versions=("6.1.0-9-amd64", "6.1.0-10-amd64"))
    assert find_kernel(host["boot_dir"], host["modules_root"]).version == "6.1.0-10-amd64"
    assert find_kernel(host["boot_dir"], host["modules_root"], "6.1.0-9-amd64").version == (
        "6.1.0-9-amd64")


def test_a_dynamically_linked_busybox_is_refused(tmp_path):
    host = fake_host(tmp_path, static=False)
    with pytest.raises(VcanVmError, match="dynamically linked.*busybox-static"):
        find_busybox(host["busybox_candidates"])


def test_static_elf_detection():
    assert is_static_elf(elf64())
    assert not is_static_elf(elf64(interpreter=True))
    assert not is_static_elf(b"#!/bin/sh\n" + bytes(64))


def test_without_qemu_main_exits_3_naming_qemu(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("PATH", str(tmp_path))
    assert vcan_vm.main(["--force-vm", "--", "true"]) == vcan_vm.EXIT_CANNOT_RUN
    assert "qemu-system-x86_64 not found on PATH" in capsys.readouterr().err


def test_host_vcan_problem_says_what_is_missing(tmp_path):
    assert "no vcan0 network interface" in host_vcan_problem("vcan0", tmp_path)
    (tmp_path / "vcan0").mkdir()
    (tmp_path / "vcan0" / "flags").write_text("0x80\n")
    assert "vcan0 exists but is down" in host_vcan_problem("vcan0", tmp_path)


# --------------------------------------------------------------------------- install script


def run_install_script(tmp_path: Path, *, installed: bool, apt: bool, uid: int):
    bin_dir = tmp_path / "fakebin"
    bin_dir.mkdir()
    tools = {
        "dpkg-query": f"printf '%s' '{'install ok installed' if installed else 'unknown'}'",
        "id": f"echo {uid}",
    }
    if apt:
        tools["apt-get"] = "echo apt-get must not run here >&2; exit 99"
    for name, body in tools.items():
        (bin_dir / name).write_text(f"#!/bin/sh\n{body}\n")
        (bin_dir / name).chmod(0o755)
    return subprocess.run([shutil.which("bash"), str(INSTALL_SCRIPT)], capture_output=True,
                          text=True, env={"PATH": str(bin_dir)}, timeout=30)


def test_install_script_does_nothing_when_all_is_installed(tmp_path):
    result = run_install_script(tmp_path, installed=True, apt=True, uid=1000)
    assert (result.returncode, result.stdout.strip()) == (
        0, "install-vcan-vm-deps: already installed: "
           "qemu-system-x86 linux-image-amd64 busybox-static kmod")


def test_install_script_says_it_needs_root(tmp_path):
    result = run_install_script(tmp_path, installed=False, apt=True, uid=1000)
    assert result.returncode == 1
    assert "needs root" in result.stderr and "sudo" in result.stderr


def test_install_script_says_when_there_is_no_apt(tmp_path):
    result = run_install_script(tmp_path, installed=False, apt=False, uid=0)
    assert result.returncode == 1
    assert "no apt-get here" in result.stderr


# --------------------------------------------------------------------------- initramfs


def test_modules_load_after_their_dependencies():
    order = module_load_order(MODULES_DEP, vcan_vm.GUEST_MODULES)
    names = [p.rsplit("/", 1)[1] for p in order]
    assert names == [
        "virtio_ring.ko", "virtio.ko", "virtio_pci_modern_dev.ko", "virtio_pci_legacy_dev.ko",
        "virtio_pci.ko", "9pnet.ko", "9pnet_virtio.ko", "netfs.ko", "fscache.ko", "9p.ko",
        "overlay.ko", "can.ko", "can-raw.ko", "can-dev.ko", "vcan.ko",
    ]


def test_built_in_modules_are_not_loaded():
    order = module_load_order(MODULES_DEP, ("overlay", "vcan"),
                              builtin="kernel/fs/overlayfs/overlay.ko\n")
    assert order == ["kernel/drivers/net/can/dev/can-dev.ko", "kernel/drivers/net/can/vcan.ko"]


def test_a_missing_module_is_named():
    with pytest.raises(VcanVmError, match="no module vcan"):
        module_load_order(MODULES_DEP.replace("vcan.ko", "vxcan.ko"), ("vcan",))


def test_init_script_is_valid_sh_in_the_right_order():
    script = init_script(["00-virtio_ring.ko", "01-vcan.ko"])
    assert subprocess.run(["sh", "-n"], input=script, text=True).returncode == 0
    steps = ["insmod /modules/00-virtio_ring.ko", "insmod /modules/01-vcan.ko",
             "ip link add dev vcan0 type vcan", "ip link set up vcan0", "mount -t 9p -o ro,",
             "mount -t overlay", "chroot /newroot /bin/sh /run/vcan-vm-command.sh",
             'report "exit $?"']
    positions = [script.index(step) for step in steps]
    assert positions == sorted(positions)
    assert script.endswith('report "exit $?"\npoweroff -f\n')


def test_command_script_runs_the_command_verbatim_in_the_directory(tmp_path):
    program = "import os, sys; print(os.getcwd(), os.environ['X'], sys.argv[1:])"
    argv = (sys.executable, "-c", program, "a b", "it's", "$HOME", "*")
    script = command_script(argv, str(tmp_path), {"X": "x y", "PATH": os.environ["PATH"]})
    out = subprocess.run(["sh", "-c", script], capture_output=True, text=True, timeout=30)
    assert out.stdout == f"{tmp_path} x y ['a b', \"it's\", '$HOME', '*']\n"


def test_guest_environment_passes_only_the_listed_names():
    env = guest_environment({"PATH": "/p", "VIRTUAL_ENV": "/v", "LC_ALL": "C", "OTHER": "o",
                             "MINE": "m", "TERM": "xterm"}, extra=("MINE",), console_is_tty=False)
    assert env == {"PATH": "/p", "VIRTUAL_ENV": "/v", "LC_ALL": "C", "MINE": "m",
                   "HOME": "/root", "TERM": "dumb", "NO_COLOR": "1", "VCAN_VM": "1"}


def _read_newc(archive: bytes) -> list[tuple[str, int, bytes, tuple[int, int]]]:
    """Parse a newc cpio archive by its specification (6-byte magic, 13 hex fields)."""
    members, pos = [], 0
    while True:
        assert archive[pos:pos + 6] == b"070701" and pos % 4 == 0
        fields = [int(archive[pos + 6 + 8 * i:pos + 14 + 8 * i], 16) for i in range(13)]
        mode, size, rdev, namesize = fields[1], fields[6], (fields[9], fields[10]), fields[11]
        name = archive[pos + 110:pos + 110 + namesize - 1].decode()
        pos = (pos + 110 + namesize + 3) // 4 * 4
        data = archive[pos:pos + size]
        pos = (pos + size + 3) // 4 * 4
        if name == "TRAILER!!!":
            assert pos == len(archive)
            return members
        members.append((name, mode, data, rdev))


def test_newc_archive_round_trips():
    entries = [CpioEntry(name="bin", mode=0o040755),
               CpioEntry(name="dev/console", mode=0o020600, rdev=(5, 1)),
               CpioEntry(name="init", mode=0o100755, data=b"#!/bin/sh\necho odd-length\n")]
    assert _read_newc(newc_archive(entries)) == [
        ("bin", 0o040755, b"", (0, 0)),
        ("dev/console", 0o020600, b"", (5, 1)),
        ("init", 0o100755, b"#!/bin/sh\necho odd-length\n", (0, 0)),
    ]


# --------------------------------------------------------------------------- kernel image


@pytest.mark.parametrize("compress", [lambda d: lzma.compress(d, format=lzma.FORMAT_XZ),
                                      gzip.compress], ids=["xz", "gzip"])
def test_the_elf_kernel_is_extracted_from_a_bzimage(compress):
    elf = elf64(notes=elf_note(b"Xen", 18, b"\0" * 4))
    payload = compress(elf) + struct.pack("<I", len(elf))  # the kernel appends the size
    assert extract_vmlinux(bzimage(payload)) == elf


def test_an_unreadable_payload_is_reported():
    with pytest.raises(VcanVmError, match="format Python cannot read"):
        extract_vmlinux(bzimage(b"\x28\xb5\x2f\xfd" + bytes(32)))  # zstd magic
    with pytest.raises(VcanVmError, match="not a bzImage"):
        extract_vmlinux(bytes(4096))


def test_the_pvh_entry_note_is_recognised():
    assert has_pvh_note(elf64(notes=elf_note(b"GNU", 3, b"1234") + elf_note(b"Xen", 18, b"abcd")))
    assert not has_pvh_note(elf64(notes=elf_note(b"Xen", 17, b"abcd")))
    assert not has_pvh_note(elf64())


# --------------------------------------------------------------------------- QEMU and status


def test_qemu_runs_without_network_and_shares_the_root_read_only(tmp_path):
    argv = qemu_command(qemu="qemu", kernel=tmp_path / "k", initrd=tmp_path / "i",
                        status_file=tmp_path / "s", memory_mib=512, cpus=2)
    joined = " ".join(argv)
    assert argv[argv.index("-nic") + 1] == "none"
    assert "-nodefaults" in argv
    assert "-netdev" not in argv and "kvm" not in joined
    assert argv[argv.index("-accel") + 1] == "tcg,thread=multi"
    fsdev = argv[argv.index("-fsdev") + 1]
    assert "path=/," in fsdev and "readonly=on" in fsdev


def test_status_lines_give_stages_and_the_exit_status():
    text = ("[    1.0] some kernel line\r\nVCANVM 4.20 stage modules\r\nVCANVM 5.00 stage run\r\n"
            "garbage\nVCANVM 9.50 exit 3\r\n")
    assert parse_status(text) == GuestStatus(
        exit_status=3, last_stage="run", failure=None,
        stage_uptimes={"modules": 4.20, "run": 5.00}, exit_uptime=9.50)


def test_a_failed_setup_has_no_exit_status():
    status = parse_status("VCANVM 4.2 stage modules\nVCANVM 4.3 fail insmod 14-vcan.ko\n")
    assert (status.exit_status, status.last_stage, status.failure) == (
        None, "modules", "insmod 14-vcan.ko")


def test_only_the_temp_dirs_of_dead_runners_are_removed(tmp_path):
    alive = tmp_path / f"vcan-vm-{os.getpid()}-abc"
    dead = tmp_path / "vcan-vm-999999999-abc"
    other = tmp_path / "vcan-vm-notes"
    for d in (alive, dead, other):
        d.mkdir()
    assert vcan_vm.remove_stale_temp_dirs(tmp_path) == [dead]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([alive.name, other.name])


def test_check_needs_no_command_and_reports_what_is_missing(monkeypatch, tmp_path, capsys):
    assert parse_args(["--check"]).check
    monkeypatch.setenv("PATH", str(tmp_path))
    assert vcan_vm.main(["--check", "--force-vm"]) == vcan_vm.EXIT_CANNOT_RUN
    assert "qemu-system-x86_64 not found on PATH" in capsys.readouterr().err


class ChunkedStream:
    """A pipe that delivers its bytes in the given chunks."""

    def __init__(self, chunks):
        self.chunks = list(chunks)

    def read1(self, size):
        return self.chunks.pop(0) if self.chunks else b""


def test_console_crlf_becomes_lf_even_across_chunks():
    out = io.BytesIO()
    vcan_vm.forward_console(ChunkedStream([b"one\r", b"\ntwo\r\n", b"50%\r100%\r"]), out)
    assert out.getvalue() == b"one\ntwo\n50%\r100%\r"


def test_console_is_drained_after_the_output_breaks():
    class Broken(io.BytesIO):
        def write(self, data):
            raise BrokenPipeError

    stream = ChunkedStream([b"a\n", b"b\n", b"c\n"])
    vcan_vm.forward_console(stream, Broken())
    assert stream.chunks == []
