# Builds the PIC16F877A firmware with gputils' gpasm: `make` (or `make firmware` at the top).
#   build/pam_v2_4mhz.hex    thesis board: XT 4 MHz, 9600 baud     (flash this one)
#   build/pam_v2_20mhz.hex   20 MHz crystal, 115200 baud
#   build/*.cod              symbols for gpsim (the tests run these builds)
GPASM ?= gpasm
SOURCES := $(wildcard src/*.asm src/*.inc)
HEX := build/pam_v2_4mhz.hex build/pam_v2_20mhz.hex
.PHONY: all clean
all: $(HEX)

build/pam_v2_%mhz.hex: $(SOURCES)
	@command -v $(GPASM) >/dev/null || { echo "error: gpasm not found; run 'make setup' (installs gputils)" >&2; exit 1; }
	@mkdir -p build
	$(GPASM) -q -D CLOCK_MHZ=$* -I src -o $@ src/pam_v2.asm

clean:
	rm -rf build
