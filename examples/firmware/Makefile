# Cross-compile the example for the MPS2 AN386 Cortex-M4 and run it in qemu.
#   make run                   (needs gcc-arm-none-eabi, libnewlib-arm-none-eabi, qemu-system-arm)
GEN ?= ../../generated/nonlinear
ELF ?= example.elf
CC := arm-none-eabi-gcc
ARCH := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
CFLAGS ?= -O2 -std=c99 -Wall -Wextra -Wpedantic -Werror -ffreestanding
LDFLAGS := -nostdlib -nostartfiles -T mps2_an386.ld -Wl,--gc-sections

$(ELF): main.c startup.c semihost.c $(GEN)/nonlinear_ctrl_f32.c
	$(CC) $(ARCH) $(CFLAGS) -I$(GEN) $(LDFLAGS) -o $@ $^ -lgcc

run: $(ELF)
	qemu-system-arm -M mps2-an386 -nographic -monitor none -serial none \
	    -semihosting-config enable=on,target=native -kernel $(ELF)

clean:
	rm -f $(ELF)

.PHONY: run clean
