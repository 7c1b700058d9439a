# Build floorloc_hx711.ino for the Arduino Uno (ATmega328P, 16 MHz) with avr-gcc and the Arduino core from
# Debian's arduino-core-avr, the same flags as the Arduino IDE (platform.txt), and print flash and RAM use.
#
#   make -C firmware                      build/floorloc_hx711-4ch.{elf,hex}, 4 channels (D2/D3 ... D8/D9)
#   make -C firmware CHANNELS=16          build/floorloc_hx711-16ch.{elf,hex}, 16 channels (a size figure: see below)
#   make -C firmware BUILD=/some/dir      build elsewhere
#
# Each channel count has its own image, named by its count: building one never replaces another's (the core,
# which does not depend on the count, is shared).
#   make -C firmware host-test            the sketch's logic natively with g++, Arduino calls mocked
#   make -C firmware simavr-harness       the emulated-Uno harness (test/uno_hx711.c, libsimavr)
#
# CHANNELS=N other than 4 puts channel i on DOUT pin 2+2i, SCK pin 3+2i.  The Uno has 18 pins besides the
# serial port's D0/D1 (D2-D13, A0-A5 = D14-D19), so at most 9 channels fit it that way; the 16-channel
# build is what the code costs in flash and RAM, for a board with more pins.

CHANNELS ?= 4
BUILD ?= build
ARDUINO_DIR ?= /usr/share/arduino
CORE_DIR := $(ARDUINO_DIR)/hardware/arduino/avr/cores/arduino
VARIANT_DIR := $(ARDUINO_DIR)/hardware/arduino/avr/variants/standard
SKETCH := floorloc_hx711/floorloc_hx711.ino
NAME := floorloc_hx711

MCU := atmega328p
F_CPU := 16000000L
FLASH_MAX := 32256
RAM_MAX := 2048

CC := avr-gcc
CXX := avr-g++
OBJCOPY := avr-objcopy
SIZE := avr-size

comma := ,
seq_pins = $(shell i=0; while [ $$i -lt $(CHANNELS) ]; do echo $$(( $(1) + 2 * i )); i=$$((i + 1)); done)
ifeq ($(CHANNELS),4)
PIN_FLAGS :=
else
PIN_FLAGS := -DFLOORLOC_DOUT_PINS="$(subst $() ,$(comma),$(strip $(call seq_pins,2)))" \
             -DFLOORLOC_SCK_PINS="$(subst $() ,$(comma),$(strip $(call seq_pins,3)))"
endif

CPPFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -DARDUINO=10819 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR \
            -I$(CORE_DIR) -I$(VARIANT_DIR)
CFLAGS := -c -g -Os -Wall -std=gnu11 -ffunction-sections -fdata-sections -flto -fno-fat-lto-objects
CXXFLAGS := -c -g -Os -Wall -std=gnu++11 -fpermissive -fno-exceptions -ffunction-sections -fdata-sections \
            -fno-threadsafe-statics -Wno-error=narrowing -flto
ASFLAGS := -c -g -x assembler-with-cpp -flto
LDFLAGS := -mmcu=$(MCU) -Wall -Os -g -flto -fuse-linker-plugin -Wl,--gc-sections

CORE_C := $(wildcard $(CORE_DIR)/*.c)
# WString.cpp (Arduino's String class) is left out: the sketch uses no String, and the Debian core's copy does not
# compile with Debian's avr-gcc 5.4 (a float buffer's size is not a constant expression there).
CORE_CXX := $(filter-out %/WString.cpp,$(wildcard $(CORE_DIR)/*.cpp))
CORE_S := $(wildcard $(CORE_DIR)/*.S)
CORE_OBJ := $(patsubst $(CORE_DIR)/%,$(BUILD)/core/%.o,$(CORE_C) $(CORE_CXX) $(CORE_S))

IMAGE := $(NAME)-$(CHANNELS)ch
ELF := $(BUILD)/$(IMAGE).elf
HEX := $(BUILD)/$(IMAGE).hex

.PHONY: all size clean host-test simavr-harness check-tools
all: $(HEX) size
	@echo "image: $(HEX)"

check-tools:
	@command -v $(CC) >/dev/null || { echo "avr-gcc not found: sudo apt-get install gcc-avr avr-libc" >&2; exit 1; }
	@test -f $(CORE_DIR)/Arduino.h || { echo "no Arduino core in $(CORE_DIR): sudo apt-get install arduino-core-avr" >&2; exit 1; }

$(BUILD)/core/%.c.o: $(CORE_DIR)/%.c | check-tools
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(CFLAGS) $< -o $@

$(BUILD)/core/%.cpp.o: $(CORE_DIR)/%.cpp | check-tools
	@mkdir -p $(dir $@)
	$(CXX) $(CPPFLAGS) $(CXXFLAGS) $< -o $@

$(BUILD)/core/%.S.o: $(CORE_DIR)/%.S | check-tools
	@mkdir -p $(dir $@)
	$(CC) $(CPPFLAGS) $(ASFLAGS) $< -o $@

$(BUILD)/core.a: $(CORE_OBJ)
	avr-gcc-ar rcs $@ $^

# The IDE's preprocessing of a sketch, for one that (like this one) defines every function before its use:
# include Arduino.h, and keep the sketch's own line numbers in the compiler's messages.
$(BUILD)/$(NAME).cpp: $(SKETCH)
	@mkdir -p $(BUILD)
	{ echo '#include <Arduino.h>'; echo '#line 1 "$(abspath $(SKETCH))"'; cat $<; } > $@

$(BUILD)/$(IMAGE).o: $(BUILD)/$(NAME).cpp
	$(CXX) $(CPPFLAGS) $(CXXFLAGS) $(PIN_FLAGS) $< -o $@

$(ELF): $(BUILD)/$(IMAGE).o $(BUILD)/core.a
	$(CC) $(LDFLAGS) -o $@ $< $(BUILD)/core.a -lm

$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

# Flash: .text + .data (the initial values of RAM are stored in flash); RAM: .data + .bss, before the stack.
size: $(ELF)
	@$(SIZE) -A $(ELF) | awk -v ch=$(CHANNELS) -v fmax=$(FLASH_MAX) -v rmax=$(RAM_MAX) \
	  '$$1 == ".text" {t = $$2} $$1 == ".data" {d = $$2} $$1 == ".bss" {b = $$2} \
	   END {printf "%d channels: flash %d of %d bytes (%.1f%%), RAM %d of %d bytes (%.1f%%) before the stack\n", \
	        ch, t + d, fmax, 100 * (t + d) / fmax, d + b, rmax, 100 * (d + b) / rmax; \
	        if (t + d > fmax || d + b > rmax) {print "does not fit the Uno" > "/dev/stderr"; exit 1}}'

# ---------------------------------------------------------------- test harnesses (firmware/test/)
HOST_CXX ?= g++
SIMAVR_CFLAGS ?= -I/usr/include/simavr
SIMAVR_LIBS ?= -lsimavr

host-test: $(BUILD)/host_sketch
$(BUILD)/host_sketch: test/host_sketch.cpp test/Arduino.h $(SKETCH)
	@mkdir -p $(BUILD)
	$(HOST_CXX) -std=c++11 -Wall -Wextra -O1 -Itest -DSKETCH='"$(abspath $(SKETCH))"' $< -o $@

simavr-harness: $(BUILD)/uno_hx711
$(BUILD)/uno_hx711: test/uno_hx711.c
	@mkdir -p $(BUILD)
	cc -std=gnu11 -O2 -Wall -Wextra $(SIMAVR_CFLAGS) $< -o $@ $(SIMAVR_LIBS) -lutil

clean:
	rm -rf $(BUILD)
