# drivers: see design.md
