# Trigger-box firmware: `make` builds $(BUILD)/triggerbox.elf and .hex for an Arduino Uno
# (ATmega328P, 16 MHz); `make mega` builds the ATmega2560 (Arduino Mega) variant.
# `make simavr` builds the simulator harness (needs libsimavr-dev, libsimavrparts, libelf-dev).
# `make flash PORT=/dev/ttyACM0` uploads through the Arduino bootloader with avrdude.

MCU ?= atmega328p
F_CPU ?= 16000000UL
BUILD ?= build
CC = avr-gcc
OBJCOPY = avr-objcopy
SIZE = avr-size
HOSTCC ?= cc

SOURCES = $(wildcard src/*.c)
HEADERS = $(wildcard src/*.h)
CFLAGS = -mmcu=$(MCU) -DF_CPU=$(F_CPU) -Os -std=gnu11 -Wall -Wextra -Werror \
	-ffunction-sections -fdata-sections -g
LDFLAGS = -mmcu=$(MCU) -Wl,--gc-sections

ELF = $(BUILD)/$(MCU)/triggerbox.elf
HEX = $(BUILD)/$(MCU)/triggerbox.hex

.PHONY: all mega simavr flash clean

all: $(HEX)

mega:
	$(MAKE) MCU=atmega2560 BUILD=$(BUILD)

$(ELF): $(SOURCES) $(HEADERS) Makefile
	mkdir -p $(dir $@)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(SOURCES)
	$(SIZE) $@

$(HEX): $(ELF)
	$(OBJCOPY) -O ihex -R .eeprom $< $@

simavr: $(BUILD)/triggerbox-sim

$(BUILD)/triggerbox-sim: simavr/triggerbox_sim.c Makefile
	mkdir -p $(BUILD)
	$(HOSTCC) -O2 -Wall -Wextra -std=gnu11 -I/usr/include/simavr -I/usr/include/simavr/parts -o $@ $< \
		-lsimavr -lsimavrparts -lelf -lutil -lpthread

PORT ?= /dev/ttyACM0
# the Uno's optiboot speaks STK500v1 ("arduino"), the Mega's bootloader STK500v2 ("wiring")
PROGRAMMER = $(if $(filter atmega2560,$(MCU)),wiring,arduino)
flash: $(HEX)
	avrdude -p $(MCU) -c $(PROGRAMMER) -P $(PORT) -b 115200 -D -U flash:w:$(HEX):i

clean:
	rm -rf $(BUILD)
