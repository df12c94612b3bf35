/* QEMU mps2-an386 (ARM AN386, Cortex-M4F): 4 MiB ZBT SSRAM1 at 0x0 holds the
   code (it plays the role of flash), 4 MiB ZBT SSRAM2/3 at 0x2000_0000 the data.
   A real board: put its flash and SRAM here (see README). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
