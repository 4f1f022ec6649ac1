#!/usr/bin/env python3
"""List Rust functions longer than N lines (from the `fn` line to its closing brace)."""
import re, sys, pathlib
limit = int(sys.argv[1]); roots = sys.argv[2:]
fn_re = re.compile(r'^(\s*)(pub(\([^)]*\))?\s+)?(const\s+|async\s+|unsafe\s+)*fn\s+(\w+)')
for root in roots:
    for path in sorted(pathlib.Path(root).rglob('*.rs')):
        lines = path.read_text().split('\n')
        for i, line in enumerate(lines):
            m = fn_re.match(line)
            if not m:
                continue
            indent = m.group(1)
            # the closing brace at the fn's indentation
            for j in range(i, len(lines)):
                if lines[j] == indent + '}' or (j == i and line.rstrip().endswith('}')):
                    break
                if j > i and lines[j].rstrip().endswith(';') and j == i:
                    break
            else:
                continue
            n = j - i + 1
            if n > limit:
                print(f'{path}:{i+1}: fn {m.group(5)}: {n} lines')
