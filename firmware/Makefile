# hapticbox firmware: native unit tests, the software-in-the-loop library and the STM32F411 image.
#
#   make test    build the core natively with the SIL HAL and run its unit tests
#   make sil     build $(BUILD)/libhbfw_sil.so (what hapticbox.target.device.sil loads)
#   make board   cross-compile $(BUILD)/hbfw_f411.elf/.bin with arm-none-eabi-gcc and print its size
#   make flash   write $(BUILD)/hbfw_f411.bin with st-flash (ST-LINK on SWD)
#
# BUILD=DIR puts every output in DIR (the tests use a temporary directory).

BUILD ?= build
CROSS ?= arm-none-eabi-
HOST_CC ?= cc

WARN := -std=c11 -Wall -Wextra -Werror -pedantic
CORE_SRC := core/hbfw.c core/hbfw_wire.c
CORE_HDR := core/hbfw.h core/hbfw_wire.h core/hal.h
SIL_SRC := sil/hal_sil.c
SIL_HDR := sil/hbfw_sil.h
BOARD_SRC := board/f411/startup.c board/f411/board.c board/f411/libc_min.c
BOARD_HDR := board/f411/stm32f411.h board/f411/board_config.h
LDSCRIPT := board/f411/stm32f411ce.ld

ARCH := -mcpu=cortex-m4 -mthumb -mfloat-abi=soft
BOARD_CFLAGS := $(WARN) $(ARCH) -Os -g -ffreestanding -fno-builtin -ffunction-sections -fdata-sections \
	-Icore -Iboard/f411 $(BOARD_DEFS)
BOARD_LDFLAGS := $(ARCH) -nostdlib -nostartfiles -T $(LDSCRIPT) -Wl,--gc-sections \
	-Wl,-Map=$(BUILD)/hbfw_f411.map -Wl,--print-memory-usage

.PHONY: all test sil board flash clean

all: test sil board

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/test_core: $(CORE_SRC) $(CORE_HDR) $(SIL_SRC) $(SIL_HDR) tests/test_core.c | $(BUILD)
	$(HOST_CC) $(WARN) -O2 -g -o $@ $(CORE_SRC) $(SIL_SRC) tests/test_core.c

test: $(BUILD)/test_core
	$(BUILD)/test_core

$(BUILD)/libhbfw_sil.so: $(CORE_SRC) $(CORE_HDR) $(SIL_SRC) $(SIL_HDR) | $(BUILD)
	$(HOST_CC) $(WARN) -O2 -fPIC -shared -o $@ $(CORE_SRC) $(SIL_SRC)

sil: $(BUILD)/libhbfw_sil.so

$(BUILD)/hbfw_f411.elf: $(CORE_SRC) $(CORE_HDR) $(BOARD_SRC) $(BOARD_HDR) $(LDSCRIPT) | $(BUILD)
	$(CROSS)gcc $(BOARD_CFLAGS) $(BOARD_LDFLAGS) -o $@ $(CORE_SRC) $(BOARD_SRC) -lgcc

$(BUILD)/hbfw_f411.bin: $(BUILD)/hbfw_f411.elf
	$(CROSS)objcopy -O binary $< $@

board: $(BUILD)/hbfw_f411.elf $(BUILD)/hbfw_f411.bin
	$(CROSS)size $(BUILD)/hbfw_f411.elf

flash: $(BUILD)/hbfw_f411.bin
	st-flash --reset write $(BUILD)/hbfw_f411.bin 0x08000000

clean:
	rm -rf $(BUILD)
