// Compiles a Flamenco job type with stand-ins for the globals the Flamenco Manager gives job
// compiler scripts (author.Task, author.Command, path, frameChunker, print, formatTimestampLocal),
// and prints the job's tasks as JSON.
//
//     node harness.js JOB_TYPE.js JOB.json
"use strict";
const fs = require("fs");
const vm = require("vm");
const posix = require("path").posix;

function parseFrames(text) {
    const frames = new Set();
    for (const part of String(text).split(",")) {
        const p = part.trim();
        if (!p) continue;
        const m = p.match(/^(-?\d+)(?:\s*-\s*(-?\d+))?$/);
        if (!m) throw `invalid frame range ${JSON.stringify(p)}`;
        const a = parseInt(m[1], 10), b = m[2] === undefined ? a : parseInt(m[2], 10);
        for (let f = Math.min(a, b); f <= Math.max(a, b); f++) frames.add(f);
    }
    return [...frames].sort((x, y) => x - y);
}

function compress(frames) {
    const out = [];
    let start = frames[0], prev = frames[0];
    for (const f of frames.slice(1).concat([null])) {
        if (f !== null && f === prev + 1) { prev = f; continue; }
        out.push(start === prev ? `${start}` : `${start}-${prev}`);
        start = prev = f;
    }
    return out.join(",");
}

function frameChunker(frames, chunkSize) {
    const all = parseFrames(frames);
    const chunks = [];
    for (let i = 0; i < all.length; i += chunkSize) chunks.push(compress(all.slice(i, i + chunkSize)));
    return chunks;
}

class Task {
    constructor(name, type) { this.name = name; this.type = type; this.commands = []; this.dependencies = []; }
    addCommand(c) { this.commands.push(c); }
    addDependency(t) { this.dependencies.push(t); }
}

const [jobTypeFile, jobFile] = process.argv.slice(2);
const job = JSON.parse(fs.readFileSync(jobFile, "utf8"));
const tasks = [];
job.addTask = (t) => tasks.push(t);
const context = vm.createContext({
    author: { Task: (name, type) => new Task(name, type), Command: (name, parameters) => ({ name, parameters }) },
    path: { join: posix.join, dirname: posix.dirname, basename: posix.basename,
            stem: (p) => posix.basename(p, posix.extname(p)) },
    frameChunker,
    print: (...args) => process.stderr.write(args.join(" ") + "\n"),
    formatTimestampLocal: (t) => new Date(t).toISOString().replace(/[-:]/g, "").slice(0, 15),
});
vm.runInContext(fs.readFileSync(jobTypeFile, "utf8") + "\n;this.JOB_TYPE = JOB_TYPE;", context, { filename: jobTypeFile });
context.compileJob(job);
process.stdout.write(JSON.stringify({
    job_type: context.JOB_TYPE,
    settings: job.settings,
    tasks: tasks.map((t) => ({ name: t.name, type: t.type, commands: t.commands,
                               dependencies: t.dependencies.map((d) => d.name) })),
}));
