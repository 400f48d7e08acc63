// SPDX-License-Identifier: GPL-3.0-or-later
//
// Skeleton Blobs Render: a Flamenco job type (https://flamenco.blender.org/) for shots that use
// the Skeleton Blobs render engine. Copy this file into the `scripts` folder beside the Flamenco
// Manager's executable and restart the Manager; the Flamenco add-on in Blender then offers it.
// Every Worker needs the Skeleton Blobs extension installed in its Blender (see the README).
//
// Tasks: a preflight (the add-on's doctor, in the Worker's Blender, on the job's file) that every
// render task waits for; render tasks of `chunk_size` frames, each starting with the same doctor,
// so that a Worker without the extension fails its task instead of rendering EEVEE frames; the
// frames as multilayer EXR (every pass) in the job's folder; and a last task that fails the job
// when any frame is missing.

const DEVICES = ["SCENE", "AUTO", "CPU", "CUDA"];

const JOB_TYPE = {
    label: "Skeleton Blobs Render",
    description: "Render frames with the Skeleton Blobs engine: a preflight first, multilayer EXR, every frame checked",
    settings: [
        // Settings for artists to determine:
        { key: "frames", type: "string", required: true,
          eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
          evalInfo: { showLinkButton: true, description: "Scene frame range" },
          description: "Frame range to render. Examples: '47', '1-30', '3, 5-10, 47-327'" },
        { key: "chunk_size", type: "int32", default: 24, propargs: { min: 1, max: 10000 }, visible: "submission",
          description: "Frames per task. Each task starts Blender and loads the kernels (a few seconds), so make a chunk take much longer" },
        { key: "device", type: "string", default: "SCENE", choices: DEVICES, visible: "submission",
          description: "Where the Workers render: the scene's setting, CUDA when present, the CPU, or CUDA (the CPU without a GPU)" },

        // render_output_root + add_path_components determine the value of render_output_path.
        { key: "render_output_root", type: "string", subtype: "dir_path", required: true, visible: "submission",
          description: "Base directory of where render output is stored. Will have some job-specific parts appended to it" },
        { key: "add_path_components", type: "int32", required: true, default: 0, propargs: { min: 0, max: 32 },
          visible: "submission",
          description: "Number of path components of the current blend file to use in the render output path" },
        { key: "render_output_path", type: "string", subtype: "file_path", editable: false,
          eval: "str(Path(abspath(settings.render_output_root), last_n_dir_parts(settings.add_path_components), jobname, '{timestamp}', 'frame_######'))",
          description: "Final file path of where render output will be saved" },

        // Automatically evaluated settings:
        { key: "blendfile", type: "string", required: true, description: "Path of the Blend file to render", visible: "web" },
    ],
};

// Python run by each Worker's Blender after it opens the file: the scene's output as multilayer
// EXR with every pass, the device when the job sets one, then the add-on's doctor, which raises
// (and Blender exits 2) when the extension, the engine or the device is missing.
function setupPython(settings) {
    const lines = [
        "import bpy",
        "s = bpy.context.scene",
        "ims = s.render.image_settings",
        "if hasattr(ims, 'media_type'): ims.media_type = 'MULTI_LAYER_IMAGE'",
        "ims.file_format = 'OPEN_EXR_MULTILAYER'",
        "ims.color_depth = '32'",
        "s.render.use_file_extension = True",
        "for vl in s.view_layers: vl.use_pass_z = vl.use_pass_normal = vl.use_pass_object_index = True",
    ];
    if (settings.device && settings.device != "SCENE") {
        lines.push(`s.skeleton_blobs.device = ${JSON.stringify(settings.device)}`);
    }
    lines.push("bpy.ops.skeleton_blobs.doctor()");
    return lines.join("\n");
}

// A chunk ("1-4", "9-10,20", "-5--1") as the render commands' arguments: Blender's --render-frame
// list ("9..10,20") for frames from 0 up; Blender reads a leading '-' there as "from the end", so a
// range with a negative frame is set as the scene's range in Python and rendered with
// --render-anim, one command each.
function renderArgs(chunk) {
    const listed = [];
    const ranges = [];
    for (const part of chunk.split(",")) {
        const m = part.trim().match(/^(-?\d+)(?:\s*-\s*(-?\d+))?$/);
        if (!m) {
            throw `invalid frame range ${JSON.stringify(part)}`;
        }
        const a = parseInt(m[1], 10), b = m[2] === undefined ? a : parseInt(m[2], 10);
        if (a >= 0 && b >= 0) {
            listed.push(a == b ? `${a}` : `${a}..${b}`);
        } else {
            ranges.push([Math.min(a, b), Math.max(a, b)]);
        }
    }
    const commands = [];
    if (listed.length) {
        commands.push({ python: "", render: ["--render-frame", listed.join(",")] });
    }
    for (const [a, b] of ranges) {
        commands.push({ python: `\ns.frame_start, s.frame_end = ${a}, ${b}`, render: ["--render-anim"] });
    }
    return commands;
}

function compileJob(job) {
    print("Skeleton Blobs Render job submitted");
    const settings = job.settings;
    if (!(settings.chunk_size >= 1)) {
        throw `chunk_size must be at least 1, not ${settings.chunk_size}`;
    }
    if (settings.device !== undefined && !DEVICES.includes(settings.device)) {
        throw `device must be one of ${DEVICES.join(", ")}, not ${JSON.stringify(settings.device)}`;
    }
    const renderOutput = renderOutputPath(job);
    settings.render_output_path = renderOutput;  // the job shows the path it used
    const renderDir = path.dirname(renderOutput);

    const preflight = author.Task("preflight", "blender");
    preflight.addCommand(author.Command("blender-render", {
        exe: "{blender}",
        exeArgs: "{blenderArgs}",
        argsBefore: [],
        blendfile: settings.blendfile,
        args: ["--python-exit-code", "2", "--python-expr", setupPython(settings)],
    }));
    job.addTask(preflight);

    const renderTasks = [];
    for (const chunk of frameChunker(settings.frames, settings.chunk_size)) {
        const task = author.Task(`render-${chunk}`, "blender");
        for (const command of renderArgs(chunk)) {
            task.addCommand(author.Command("blender-render", {
                exe: "{blender}",
                exeArgs: "{blenderArgs}",
                argsBefore: [],
                blendfile: settings.blendfile,
                args: [
                    "--python-exit-code", "2",
                    "--python-expr", setupPython(settings) + command.python,
                    "--render-output", renderOutput,
                    ...command.render,
                ],
            }));
        }
        task.addDependency(preflight);
        job.addTask(task);
        renderTasks.push(task);
    }

    const check = author.Task("check-frames", "misc");
    check.addCommand(author.Command("exec", {
        exe: "{blender}",
        args: ["-b", "--factory-startup", "--python-exit-code", "2", "--python-expr",
               checkPython(settings.frames, renderOutput)],
    }));
    for (const task of renderTasks) {
        check.addDependency(task);
    }
    job.addTask(check);
}

// Do field replacement on the render output path.
function renderOutputPath(job) {
    const out = job.settings.render_output_path;
    if (!out) {
        throw "no render_output_path setting!";
    }
    return out.replace(/{([^}]+)}/g, (match, group0) => {
        switch (group0) {
        case "timestamp":
            return formatTimestampLocal(job.created);
        default:
            return match;
        }
    });
}

// Python that lists the file Blender writes for each frame (the run of '#' in the output path
// replaced by the frame number, zero-padded to its length after the sign, and the extension of
// multilayer EXR) and raises when any is missing: Blender then exits 2 and the task fails. The
// frames go in as their range text, so the command stays short however long the shot.
function checkPython(frames, renderOutput) {
    return [
        "import os, re",
        `frames, output = ${JSON.stringify(String(frames))}, ${JSON.stringify(renderOutput)}`,
        "wanted = set()",
        "for part in filter(None, (p.strip() for p in frames.split(','))):",
        "    m = re.fullmatch(r'(-?\\d+)(?:\\s*-\\s*(-?\\d+))?', part)",
        "    if not m: raise RuntimeError(f'invalid frame range {part!r}')",
        "    a = int(m[1]); b = int(m[2]) if m[2] else a",
        "    wanted.update(range(min(a, b), max(a, b) + 1))",
        "hashes = re.search('#+', output)",
        "width = len(hashes[0]) if hashes else 4",
        "def name(f):",
        "    number = ('-' if f < 0 else '') + str(abs(f)).zfill(width)",
        "    return (output[:hashes.start()] + number + output[hashes.end():] if hashes else output + number) + '.exr'",
        "files = [name(f) for f in sorted(wanted)]",
        "missing = [f for f in files if not os.path.isfile(f) or os.path.getsize(f) == 0]",
        "print(f'Skeleton Blobs: {len(files) - len(missing)} of {len(files)} frames present')",
        "if missing: raise RuntimeError(f'{len(missing)} frame(s) missing: ' + ', '.join(missing[:10]))",
    ].join("\n");
}
