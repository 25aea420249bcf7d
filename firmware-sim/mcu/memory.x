/* The budget of a real chip: the Nordic nRF52840 (Cortex-M4F, 1 MiB flash,
 * 256 KiB RAM). The linker refuses a firmware that does not fit.
 *
 * The addresses are those of the emulated board, QEMU's mps2-an386 (code
 * memory at 0x00000000, data memory at 0x20000000, 4 MiB each); only the
 * lengths are the chip's. On an nRF52840 FLASH starts at 0x00000000 and RAM
 * at 0x20000000 as well. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 256K
}
