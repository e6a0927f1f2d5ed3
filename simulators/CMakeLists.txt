# simulators: see design.md
