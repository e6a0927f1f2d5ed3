# bench: see design.md
