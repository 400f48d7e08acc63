"""Operators that run modal, a step per timer event, with Blender's progress and Esc: the Bake
Mesh Sequence and the turntable. The operator class declares `modal_timer = None`."""


def start_modal(op, context, total: int):
    """Run `op` modal, one step per timer event, with the window manager's progress over `total`."""
    wm = context.window_manager
    op.modal_timer = wm.event_timer_add(0.001, window=context.window)
    wm.progress_begin(0, total)
    wm.modal_handler_add(op)
    return {"RUNNING_MODAL"}


def end_modal(op, context):
    """Undo start_modal: the timer, the progress and the status text (nothing if it never ran)."""
    if op.modal_timer is None:
        return
    wm = context.window_manager
    wm.event_timer_remove(op.modal_timer)
    op.modal_timer = None
    wm.progress_end()
    context.workspace.status_text_set(None)
