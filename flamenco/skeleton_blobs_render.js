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
        { key: "device", type: "string", default: "SCENE", choices: ["SCENE", "AUTO", "CPU", "CUDA"], visible: "submission",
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
        lines.push(`s.skeleton_blobs.device = '${settings.device}'`);
    }
    lines.push("bpy.ops.skeleton_blobs.doctor()");
    return lines.join("\n");
}

function compileJob(job) {
    print("Skeleton Blobs Render job submitted");
    const settings = job.settings;
    if (!(settings.chunk_size >= 1)) {
        throw `chunk_size must be at least 1, not ${settings.chunk_size}`;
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
        task.addCommand(author.Command("blender-render", {
            exe: "{blender}",
            exeArgs: "{blenderArgs}",
            argsBefore: [],
            blendfile: settings.blendfile,
            args: [
                "--python-exit-code", "2",
                "--python-expr", setupPython(settings),
                "--render-output", renderOutput,
                "--render-frame", chunk.replaceAll("-", ".."),  // Blender's frame range notation
            ],
        }));
        task.addDependency(preflight);
        job.addTask(task);
        renderTasks.push(task);
    }

    const check = author.Task("check-frames", "misc");
    check.addCommand(author.Command("exec", {
        exe: "{blender}",
        args: ["-b", "--factory-startup", "--python-exit-code", "2", "--python-expr",
               checkPython(expectedFrames(settings.frames, renderOutput))],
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

// The file Blender writes for each frame: the run of '#' in the output path replaced by the frame
// number padded to its length, and the extension of multilayer EXR.
function expectedFrames(frames, renderOutput) {
    const hashes = renderOutput.match(/#+/);
    const width = hashes ? hashes[0].length : 4;
    const files = [];
    for (const chunk of frameChunker(frames, 1)) {
        const frame = parseInt(chunk, 10);
        const number = (frame < 0 ? "-" : "") + String(Math.abs(frame)).padStart(width, "0");
        const name = hashes ? renderOutput.replace(/#+/, number) : renderOutput + number;
        files.push(name + ".exr");
    }
    return files;
}

// Python that raises when any of the files is missing (Blender then exits 2 and the task fails).
function checkPython(files) {
    return [
        "import os",
        `files = ${JSON.stringify(files)}`,
        "missing = [f for f in files if not os.path.isfile(f) or os.path.getsize(f) == 0]",
        "print(f'Skeleton Blobs: {len(files) - len(missing)} of {len(files)} frames present')",
        "if missing: raise RuntimeError(f'{len(missing)} frame(s) missing: ' + ', '.join(missing[:10]))",
    ].join("\n");
}
