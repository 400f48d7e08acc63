"""What a Flamenco Worker's `blender -b FILE --python-exit-code 2 --python-expr EXPR ...` does with
the Python of a job's command, with bpy from PyPI instead of a Blender executable:

    python blender.py [--with-addon] FILE.blend EXPR

Opens the file (the add-on registered first with --with-addon, as an installed extension is),
runs EXPR, and exits 2 if it raises, as Blender does with --python-exit-code 2."""

import sys
import traceback

args = sys.argv[1:]
with_addon = args[0] == "--with-addon"
blend, expr = args[1:] if with_addon else args
import bpy  # noqa: E402

if with_addon:
    import skeleton_blobs

    skeleton_blobs.register()
bpy.ops.wm.open_mainfile(filepath=blend, load_ui=False)
try:
    exec(compile(expr, "<python-expr>", "exec"), {"__name__": "__main__"})
except Exception:
    traceback.print_exc()
    sys.exit(2)
