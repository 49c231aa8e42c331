# MicroPython user C module `tvude` (make-based ports, e.g. mimxrt for the TEENSY41 board):
#   make -C ports/mimxrt BOARD=TEENSY41 USER_C_MODULES=<codegen out>/usermod
# The generated core sits two folders up (the `tvude codegen` output folder).
TVUDE_MOD_DIR := $(USERMOD_DIR)
TVUDE_CORE_DIR := $(TVUDE_MOD_DIR)/../..

SRC_USERMOD_C += $(TVUDE_MOD_DIR)/modtvude.c
# the core has no qstrs: library sources are not scanned for them
SRC_USERMOD_LIB_C += $(TVUDE_CORE_DIR)/tvude_gen.c $(TVUDE_CORE_DIR)/tvude.c
CFLAGS_USERMOD += -I$(TVUDE_CORE_DIR) -ffp-contract=off
