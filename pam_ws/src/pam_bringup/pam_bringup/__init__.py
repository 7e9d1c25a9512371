"""The pam command, rig parameter files and launch files for the PAM suite."""
