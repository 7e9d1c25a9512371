"""Real-time simulator of the PAM arm and a virtual PIC on a pseudo-terminal."""
