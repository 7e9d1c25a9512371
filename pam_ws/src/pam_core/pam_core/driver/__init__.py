"""The driver's pure side: PIC serial protocol codec, sensing, safety, configuration."""
