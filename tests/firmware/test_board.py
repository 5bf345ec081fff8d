"""The STM32F411 board port cross-compiles with arm-none-eabi-gcc, and its image starts right.

Nothing here runs on silicon: the image is only built and inspected.
"""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
FLASH = 0x0800_0000
FLASH_END = FLASH + 512 * 1024
ESTACK = 0x2000_0000 + 128 * 1024


def _tool(name: str) -> str:
    path = shutil.which(name)
    assert path, (
        f"{name} is missing: install the Arm cross toolchain "
        "(apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)"
    )
    return path


@pytest.fixture(scope="module")
def build(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    _tool("arm-none-eabi-gcc")
    make = shutil.which("make")
    assert make, "GNU make is needed to build the firmware (apt-get install make)"
    out = tmp_path_factory.mktemp("board")
    proc = subprocess.run(
        [make, "-C", str(REPO / "firmware"), "board", f"BUILD={out}"],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log
    return out, log


def test_the_board_image_builds_without_warnings_and_prints_its_size(build: tuple[Path, str]) -> None:
    out, log = build
    assert "warning" not in log.lower(), log
    m = re.search(r"^\s*(\d+)\s+(\d+)\s+(\d+)\s+\d+\s+[0-9a-f]+\s+\S*hbfw_f411\.elf$", log, re.MULTILINE)
    assert m, f"arm-none-eabi-size's table is missing:\n{log}"
    text, data, bss = (int(g) for g in m.groups())
    assert 2_000 < text + data < 64 * 1024  # core + port, no library bloat
    assert bss < 16 * 1024
    assert "FLASH:" in log  # the linker's memory usage too
    assert (out / "hbfw_f411.bin").stat().st_size == text + data


def _symbols(elf: Path) -> dict[str, int]:
    nm = subprocess.run(
        [_tool("arm-none-eabi-nm"), str(elf)], capture_output=True, text=True, timeout=60, check=True
    ).stdout
    syms = {}
    for line in nm.splitlines():
        parts = line.split()
        if len(parts) == 3:
            syms[parts[2]] = int(parts[0], 16)
    return syms


def test_the_vector_table_is_at_the_flash_origin(build: tuple[Path, str]) -> None:
    out, _ = build
    elf = out / "hbfw_f411.elf"
    header = subprocess.run(
        [_tool("arm-none-eabi-readelf"), "-h", "-S", str(elf)],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert re.search(r"Machine:\s+ARM", header)
    assert re.search(r"\.isr_vector\s+PROGBITS\s+08000000\s", header), header
    syms = _symbols(elf)
    assert syms["vector_table"] == FLASH
    assert syms["_estack"] == ESTACK
    words = struct.unpack_from("<102I", (out / "hbfw_f411.bin").read_bytes())
    assert words[0] == ESTACK  # initial stack pointer
    reset = words[1]
    assert reset & 1  # Thumb
    assert reset & ~1 == syms["Reset_Handler"]
    assert FLASH <= reset < FLASH_END
    # the interrupts the port uses point at its handlers, not at the default loop
    assert words[16 + 50] == syms["TIM5_IRQHandler"] | 1
    assert words[16 + 37] == syms["USART1_IRQHandler"] | 1
    assert words[3] == syms["HardFault_Handler"] | 1
    assert syms["HardFault_Handler"] != syms["Default_Handler"]
