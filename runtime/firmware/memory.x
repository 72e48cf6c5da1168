/* QEMU mps2-an386 (Cortex-M4): 4 MiB ZBT SSRAM1 at 0 holds the code (our
   "flash"), 4 MiB ZBT SSRAM2/3 at 0x20000000 is data RAM. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM : ORIGIN = 0x20000000, LENGTH = 4M
}
