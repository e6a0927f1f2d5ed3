# protocol: see design.md
