// The in-page replay of a behaviour recording (replay.py writes its payload into #tsr-data).
// One clock for every arena: frame k is the same time in each (arenas of one experiment share
// the control period and the thinning); an arena with fewer frames holds its last one.
(function () {
  "use strict";
  const data = JSON.parse(document.getElementById("tsr-data").textContent);
  const TRAIL_S = 10; // each robot trails its path over the last TRAIL_S seconds

  function floats(b64) {
    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
    return new Float32Array(bytes.buffer);
  }

  const canvases = document.querySelectorAll("#taichi-swarm-replay canvas");
  const arenas = data.arenas.map((a, i) => {
    const canvas = canvases[i];
    const images = a.fields.map((f) => {
      const img = new Image();
      img.src = f.src;
      img.onload = () => draw();
      return { from: f.from_frame, img: img };
    });
    return Object.assign({}, a, {
      pos: floats(a.positions),
      head: floats(a.headings),
      canvas: canvas,
      ctx: canvas.getContext("2d"),
      caption: canvas.parentElement.querySelector(".tsr-caption"),
      images: images,
    });
  });
  const frames = Math.max(...arenas.map((a) => a.frames));
  const dt = arenas.length ? arenas[0].dt : 1;
  const slider = document.getElementById("tsr-slider");
  const button = document.getElementById("tsr-play");
  const timeLabel = document.getElementById("tsr-time");
  const speed = document.getElementById("tsr-speed");
  const repetition = document.getElementById("tsr-repetition");
  slider.max = String(frames - 1);

  let frame = 0;
  let playing = false;
  let last = null; // time stamp of the previous animation step, ms
  let carry = 0; // frames owed to the clock, fractional

  function toCanvas(a, x, y) {
    const [x0, y0, side] = a.view;
    const s = a.canvas.width / side;
    return [(x - x0) * s, a.canvas.height - (y - y0) * s]; // y up
  }

  function drawArena(a) {
    const ctx = a.ctx;
    const W = a.canvas.width;
    const H = a.canvas.height;
    const r = Math.min(Number(repetition.value), a.repetitions - 1);
    const k = Math.min(frame, a.frames - 1);
    ctx.fillStyle = "#ffffff";
    ctx.fillRect(0, 0, W, H);
    let field = a.images[0];
    for (const f of a.images) if (f.from <= k) field = f;
    if (field && field.img.complete) ctx.drawImage(field.img, 0, 0, W, H);
    if (a.walls) {
      const [ax, ay] = toCanvas(a, 0, a.arena);
      const [bx, by] = toCanvas(a, a.arena, 0);
      ctx.strokeStyle = "#333333";
      ctx.lineWidth = 2;
      ctx.strokeRect(ax, ay, bx - ax, by - ay);
    }
    const N = a.robots;
    const F = a.frames;
    const scale = W / a.view[2];
    const radius = Math.max(4, a.robot_radius * scale); // visible in a 45 m arena
    const back = Math.min(k, Math.round(TRAIL_S / a.dt));
    ctx.lineWidth = 1;
    ctx.strokeStyle = a.colour;
    ctx.globalAlpha = 0.45;
    for (let i = 0; i < N; i++) {
      ctx.beginPath();
      for (let j = k - back; j <= k; j++) {
        const o = ((r * F + j) * N + i) * 2;
        const [x, y] = toCanvas(a, a.pos[o], a.pos[o + 1]);
        if (j === k - back) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
      }
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
    for (let i = 0; i < N; i++) {
      const o = ((r * F + k) * N + i) * 2;
      const h = a.head[(r * F + k) * N + i];
      const [x, y] = toCanvas(a, a.pos[o], a.pos[o + 1]);
      ctx.beginPath();
      ctx.arc(x, y, radius, 0, 2 * Math.PI);
      ctx.fillStyle = a.colour;
      ctx.fill();
      ctx.lineWidth = 1;
      ctx.strokeStyle = "#000000";
      ctx.stroke();
      ctx.beginPath();
      ctx.moveTo(x, y);
      ctx.lineTo(x + 1.8 * radius * Math.cos(h), y - 1.8 * radius * Math.sin(h));
      ctx.lineWidth = 2;
      ctx.stroke();
    }
    a.caption.textContent =
      `Φ = ${a.order[r][k].toFixed(2)}, f = ${a.mean_field[r][k].toFixed(2)}` +
      ` (run ${a.run}, evolved fitness ${a.evolution_fitness.toFixed(3)})`;
  }

  function draw() {
    for (const a of arenas) drawArena(a);
    slider.value = String(frame);
    timeLabel.textContent = `t = ${(frame * dt).toFixed(1)} s`;
    button.textContent = playing ? "pause" : "play";
  }

  function seek(k) {
    frame = Math.max(0, Math.min(frames - 1, Math.round(Number(k))));
    draw();
  }

  function step(now) {
    if (!playing) return;
    if (last !== null) {
      carry += ((now - last) / 1000) * Number(speed.value) / dt;
      const n = Math.floor(carry);
      carry -= n;
      if (n > 0) {
        frame = Math.min(frames - 1, frame + n);
        if (frame === frames - 1) playing = false;
        draw();
      }
    }
    last = now;
    if (playing) requestAnimationFrame(step);
  }

  function play() {
    if (playing) return;
    if (frame >= frames - 1) frame = 0;
    playing = true;
    last = null;
    carry = 0;
    draw();
    requestAnimationFrame(step);
  }

  function pause() {
    playing = false;
    draw();
  }

  button.addEventListener("click", () => (playing ? pause() : play()));
  slider.addEventListener("input", () => seek(slider.value));
  repetition.addEventListener("change", draw);
  window.taichiSwarmReplay = {
    frames: frames,
    frame: () => frame,
    playing: () => playing,
    play: play,
    pause: pause,
    seek: seek,
  };
  draw();
})();
