"""The simulator's pure side: plant core, real-time loop, faults, the emulated PIC."""
