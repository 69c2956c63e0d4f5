# All sweep members in this process as one vmapped program (the default).
kind: inline
