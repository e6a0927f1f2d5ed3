# daemon: see design.md
