// Time Machine viewer: pans and zooms over per-tile H.264 videos in CREATE Lab's layout
// (docs/timemachine.md). Geometry and rules, one place each:
//
// * view = {cx, cy, scale}: the source pixel at the canvas centre, CSS px per source px.
// * level(scale) = clamp(round(log2(scale * devicePixelRatio) + nlevels - 1), 0, nlevels - 1):
//   level pixels are shown between 0.71 and 1.41 device px.
// * Visible tiles of a level (subsample s = 2^(nlevels-1-level)): the non-overlapping grid of
//   videos, grid cell (i, j) = level pixels [i*vw, (i+1)*vw) x [j*vh, (j+1)*vh), file
//   <dataset>/<level>/<j*tileStride>/<i*tileStride>.mp4; a cell is visible when it overlaps the
//   view rectangle clipped to the image with positive area. Only those videos are requested.
// * Time: every tile is paused and seeked to the wanted frame f (currentTime (f+0.5)/fps); when
//   every visible tile of the current level has frame f decoded, all of them are copied to their
//   tile buffers at once and drawn: tiles on screen never disagree in time. Playing steps f at
//   fps (slower if seeking cannot keep up). Tiles of the previous level stay drawn under the new
//   ones until those are ready, then are released.
"use strict";

class TimeMachineViewer {
  constructor(container, rootUrl) {
    this.el = container;
    this.root = rootUrl.replace(/\/+$/, "");
    this.canvas = container.querySelector(".tm-canvas");
    this.ctx = this.canvas.getContext("2d");
    this.tiles = new Map();          // key "level/row/col" (file indices) -> tile
    this.requested = [];             // every video URL requested, in order (for tests and stats)
    this.shown = 0;                  // frame index drawn on the canvas
    this.pending = null;             // frame index being seeked to, or null
    this.playing = false;
    this.lastStep = 0;
    this.dirty = true;
    this.ready = false;
    this.loaded = this._load().catch((err) => this._fail(err));
  }

  // ---- metadata --------------------------------------------------------------------------
  async _load() {
    const get = async (url) => {
      const response = await fetch(url);
      if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
      return response.json();
    };
    this.tm = await get(`${this.root}/tm.json`);
    const dataset = this.tm.datasets[0];
    this.datasetUrl = `${this.root}/${dataset.id}`;
    const r = this.r = await get(`${this.datasetUrl}/r.json`);
    this.width = r.width; this.height = r.height;
    this.vw = r.video_width; this.vh = r.video_height;
    this.nlevels = r.nlevels; this.frames = r.frames; this.fps = r.fps;
    this.stride = r.tileStride || Math.round(r.video_width / r.tile_width) || 1;
    this.labels = this.tm["capture-times"] || [];
    this.el.querySelector(".tm-title").textContent = this.tm.name || "";
    const slider = this.el.querySelector(".tm-slider");
    slider.max = String(this.frames - 1);
    this._bindUi();
    this._resize();
    this.home(true);
    this.ready = true;
    this._updateTimeLabel();
    requestAnimationFrame((t) => this._tick(t));
  }

  _fail(err) {
    const box = this.el.querySelector(".tm-error");
    box.hidden = false;
    box.textContent = `Cannot open this Time Machine: ${err.message || err}`;
    this.error = String(err.message || err);
  }

  // ---- geometry --------------------------------------------------------------------------
  subsample(level) { return 2 ** (this.nlevels - 1 - level); }

  levelFor(scale) {
    const ideal = Math.log2(scale * (window.devicePixelRatio || 1)) + this.nlevels - 1;
    return Math.min(this.nlevels - 1, Math.max(0, Math.round(ideal)));
  }

  viewRect(view = this.view) {
    const hw = this.vpW / (2 * view.scale), hh = this.vpH / (2 * view.scale);
    return {x0: view.cx - hw, x1: view.cx + hw, y0: view.cy - hh, y1: view.cy + hh};
  }

  visibleCells(level, view = this.view) {
    const s = this.subsample(level), rect = this.viewRect(view);
    const x0 = Math.max(0, rect.x0), x1 = Math.min(this.width, rect.x1);
    const y0 = Math.max(0, rect.y0), y1 = Math.min(this.height, rect.y1);
    const cells = [];
    if (x1 <= x0 || y1 <= y0) return cells;
    const cw = this.vw * s, ch = this.vh * s;
    for (let j = Math.floor(y0 / ch); j < Math.ceil(y1 / ch); j++)
      for (let i = Math.floor(x0 / cw); i < Math.ceil(x1 / cw); i++) cells.push({level, i, j});
    return cells;
  }

  cellKey(c) { return `${c.level}/${c.j * this.stride}/${c.i * this.stride}`; }

  // ---- tiles -----------------------------------------------------------------------------
  _tile(cell) {
    const key = this.cellKey(cell);
    let tile = this.tiles.get(key);
    if (tile) return tile;
    const url = `${this.datasetUrl}/${key}.mp4`;
    const s = this.subsample(cell.level);
    const levelW = Math.ceil(this.width / s), levelH = Math.ceil(this.height / s);
    tile = {key, url, level: cell.level, row: cell.j * this.stride, col: cell.i * this.stride, i: cell.i, j: cell.j,
            // level pixels of this video inside the image (the rest of the video is black padding)
            cw: Math.min(this.vw, levelW - cell.i * this.vw), ch: Math.min(this.vh, levelH - cell.j * this.vh),
            video: document.createElement("video"), buffer: document.createElement("canvas"),
            loaded: false, failed: false, seeking: false, want: null, at: null, frame: null};
    tile.buffer.width = this.vw; tile.buffer.height = this.vh;
    const v = tile.video;
    v.muted = true; v.playsInline = true; v.preload = "auto"; v.disableRemotePlayback = true;
    v.crossOrigin = "anonymous";   // a Time Machine on another origin (CORS) still draws untainted
    v.addEventListener("loadeddata", () => { tile.loaded = true; this._seekTile(tile, this.pending ?? this.shown); });
    v.addEventListener("seeked", () => this._onSeeked(tile));
    v.addEventListener("error", () => { tile.failed = true; this.dirty = true; });
    v.src = url;
    this.requested.push(url);
    this.tiles.set(key, tile);
    return tile;
  }

  _release(tile) {
    tile.video.removeAttribute("src");
    tile.video.load();
    this.tiles.delete(tile.key);
  }

  _seekTile(tile, frame) {
    tile.want = frame;
    if (!tile.loaded || tile.seeking) return;          // _onSeeked re-seeks if still behind
    if (tile.at === frame) { this._onSeeked(tile); return; }
    tile.seeking = true;
    tile.video.currentTime = (frame + 0.5) / this.fps;
  }

  _onSeeked(tile) {
    tile.seeking = false;
    tile.at = Math.round(tile.video.currentTime * this.fps - 0.5);
    if (tile.at !== tile.want) { this._seekTile(tile, tile.want); return; }
    if (tile.at === this.shown && this.pending === null) this._capture(tile);   // a newcomer
    this._maybeCommit();
  }

  _capture(tile) {
    const g = tile.buffer.getContext("2d");
    g.drawImage(tile.video, 0, 0, this.vw, this.vh);
    tile.frame = tile.at;
    this.dirty = true;
  }

  requiredTiles() {
    return this.visibleCells(this.level).map((c) => this.tiles.get(this.cellKey(c))).filter((t) => t && !t.failed);
  }

  _maybeCommit() {
    if (this.pending === null) return;
    const f = this.pending;
    if (!this.requiredTiles().every((t) => t.at === f && !t.seeking)) return;
    for (const tile of this.tiles.values()) if (tile.at === f && !tile.seeking) this._capture(tile);
    this.shown = f;
    this.pending = null;
    this._updateTimeLabel();
    this._prune();
  }

  // Request the current level's visible tiles; keep other tiles only as stand-ins while needed.
  _updateTiles() {
    this.level = this.levelFor(this.view.scale);
    for (const c of this.visibleCells(this.level)) this._tile(c);
    this._prune();
  }

  _prune() {
    const required = new Set(this.requiredTiles().map((t) => t.key));
    const allReady = this.requiredTiles().every((t) => t.frame === this.shown);
    const rect = this.viewRect();
    for (const tile of [...this.tiles.values()]) {
      if (required.has(tile.key)) continue;
      const s = this.subsample(tile.level);
      const x0 = tile.i * this.vw * s, y0 = tile.j * this.vh * s;
      const onScreen = x0 < rect.x1 && x0 + tile.cw * s > rect.x0 && y0 < rect.y1 && y0 + tile.ch * s > rect.y0;
      if (allReady || !onScreen || tile.frame === null) this._release(tile);
    }
  }

  // ---- time ------------------------------------------------------------------------------
  seek(frame) {
    frame = Math.max(0, Math.min(this.frames - 1, Math.round(frame)));
    if (frame === this.shown && this.pending === null) return;
    this.pending = frame;
    for (const tile of this.tiles.values()) this._seekTile(tile, frame);
    this._maybeCommit();
  }

  play() { this.playing = true; this.lastStep = 0; this._updatePlayButton(); }
  pause() { this.playing = false; this._updatePlayButton(); }
  toggle() { this.playing ? this.pause() : this.play(); }

  _updatePlayButton() { this.el.querySelector(".tm-play").innerHTML = this.playing ? "&#10074;&#10074;" : "&#9654;"; }

  _updateTimeLabel() {
    this.el.querySelector(".tm-slider").value = String(this.pending ?? this.shown);
    this.el.querySelector(".tm-time").textContent = this.labels[this.shown] ?? `frame ${this.shown}`;
  }

  // ---- view ------------------------------------------------------------------------------
  setView(cx, cy, scale, immediate = false) {
    const fit = this.fitScale();
    scale = Math.min(Math.max(scale, fit / 4), 8);     // from a quarter of the whole image to 8 px per pixel
    this.target = {cx: Math.min(Math.max(cx, 0), this.width), cy: Math.min(Math.max(cy, 0), this.height), scale};
    if (immediate || !this.view) { this.view = {...this.target}; this._updateTiles(); }
    this.dirty = true;
  }

  fitScale() { return Math.min(this.vpW / this.width, this.vpH / this.height); }
  home(immediate = false) { this.setView(this.width / 2, this.height / 2, this.fitScale(), immediate); }

  // Zoom by ``factor`` keeping the source point under screen point (sx, sy) fixed.
  zoomBy(factor, sx = this.vpW / 2, sy = this.vpH / 2, immediate = false) {
    const t = this.target || this.view;
    const px = t.cx + (sx - this.vpW / 2) / t.scale, py = t.cy + (sy - this.vpH / 2) / t.scale;
    const scale = t.scale * factor;
    this.setView(px - (sx - this.vpW / 2) / scale, py - (sy - this.vpH / 2) / scale, scale, immediate);
  }

  _resize() {
    const dpr = window.devicePixelRatio || 1;
    this.vpW = this.canvas.clientWidth; this.vpH = this.canvas.clientHeight;
    this.canvas.width = Math.round(this.vpW * dpr); this.canvas.height = Math.round(this.vpH * dpr);
    this.dirty = true;
    if (this.view) this._updateTiles();
  }

  // ---- frame loop ------------------------------------------------------------------------
  _tick(now) {
    if (this.target && this.view) {
      const v = this.view, t = this.target, k = 0.3;
      const ds = Math.log(t.scale / v.scale);
      if (Math.abs(ds) > 1e-4 || Math.abs(t.cx - v.cx) * v.scale > 0.05 || Math.abs(t.cy - v.cy) * v.scale > 0.05) {
        const close = Math.abs(ds) < 2e-3 && Math.abs(t.cx - v.cx) * v.scale < 0.5 && Math.abs(t.cy - v.cy) * v.scale < 0.5;
        this.view = close ? {...t} : {cx: v.cx + k * (t.cx - v.cx), cy: v.cy + k * (t.cy - v.cy), scale: v.scale * Math.exp(k * ds)};
        this._updateTiles();
        this.dirty = true;
      }
    }
    if (this.playing && this.pending === null && now - this.lastStep >= 1000 / this.fps) {
      this.lastStep = now;
      this.seek((this.shown + 1) % this.frames);
    }
    if (this.dirty) { this._draw(); this.dirty = false; }
    requestAnimationFrame((t) => this._tick(t));
  }

  _draw() {
    const ctx = this.ctx, dpr = window.devicePixelRatio || 1, v = this.view;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = "#000";
    ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.imageSmoothingEnabled = true;
    const tiles = [...this.tiles.values()].filter((t) => t.frame === this.shown).sort((a, b) => a.level - b.level);
    for (const tile of tiles) {
      const s = this.subsample(tile.level), k = v.scale * s * dpr;
      const x = (tile.i * this.vw * s - v.cx) * v.scale * dpr + this.canvas.width / 2;
      const y = (tile.j * this.vh * s - v.cy) * v.scale * dpr + this.canvas.height / 2;
      ctx.drawImage(tile.buffer, 0, 0, tile.cw, tile.ch, x, y, tile.cw * k, tile.ch * k);
    }
    this._drawScaleBar();
  }

  _drawScaleBar() {
    const bar = this.el.querySelector(".tm-scalebar");
    const mpc = this.tm.physical_width;
    if (!mpc) { bar.hidden = true; return; }
    const pxPerMpc = this.view.scale * this.width / mpc;     // CSS px per Mpc/h
    let length = 10 ** Math.floor(Math.log10(150 / pxPerMpc));
    for (const m of [5, 2]) if (m * length * pxPerMpc <= 150) { length *= m; break; }
    bar.querySelector(".tm-scalebar-bar").style.width = `${length * pxPerMpc}px`;
    bar.querySelector(".tm-scalebar-label").textContent =
      length >= 1 ? `${+length.toPrecision(3)} Mpc/h` : `${+(length * 1000).toPrecision(3)} kpc/h`;
    this.scaleBar = {mpc: length, px: length * pxPerMpc};
  }

  // ---- input -----------------------------------------------------------------------------
  _bindUi() {
    const q = (sel) => this.el.querySelector(sel);
    q(".tm-play").addEventListener("click", () => this.toggle());
    q(".tm-zoom-in").addEventListener("click", () => this.zoomBy(2));
    q(".tm-zoom-out").addEventListener("click", () => this.zoomBy(0.5));
    q(".tm-home").addEventListener("click", () => this.home());
    const slider = q(".tm-slider");
    slider.addEventListener("input", () => { this.pause(); this.seek(Number(slider.value)); });
    window.addEventListener("resize", () => this._resize());
    window.addEventListener("keydown", (e) => {
      if (e.key === " ") { this.toggle(); e.preventDefault(); }
      else if (e.key === "ArrowRight") { this.pause(); this.seek(this.shown + 1); }
      else if (e.key === "ArrowLeft") { this.pause(); this.seek(this.shown - 1); }
      else if (e.key === "+" || e.key === "=") this.zoomBy(2);
      else if (e.key === "-") this.zoomBy(0.5);
      else if (e.key === "0") this.home();
    });
    const c = this.canvas;
    let drag = null;
    c.addEventListener("pointerdown", (e) => { drag = {x: e.clientX, y: e.clientY}; c.setPointerCapture(e.pointerId); c.classList.add("dragging"); });
    c.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const t = this.target || this.view;
      this.setView(t.cx - (e.clientX - drag.x) / t.scale, t.cy - (e.clientY - drag.y) / t.scale, t.scale, true);
      drag = {x: e.clientX, y: e.clientY};
    });
    const end = () => { drag = null; c.classList.remove("dragging"); };
    c.addEventListener("pointerup", end);
    c.addEventListener("pointercancel", end);
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      const rect = c.getBoundingClientRect();
      this.zoomBy(Math.exp(-e.deltaY * 0.002), e.clientX - rect.left, e.clientY - rect.top);
    }, {passive: false});
    c.addEventListener("dblclick", (e) => {
      const rect = c.getBoundingClientRect();
      this.zoomBy(e.shiftKey ? 0.5 : 2, e.clientX - rect.left, e.clientY - rect.top);
    });
  }

  // ---- introspection (tests, debugging) --------------------------------------------------
  state() {
    return {
      ready: this.ready, error: this.error || null, level: this.level, view: this.view && {...this.view},
      viewport: [this.vpW, this.vpH], shown: this.shown, pending: this.pending, playing: this.playing,
      frames: this.frames, label: this.labels[this.shown] ?? null, scaleBar: this.scaleBar || null,
      requested: [...this.requested],
      tiles: [...this.tiles.values()].map((t) => ({key: t.key, url: t.url, level: t.level, row: t.row, col: t.col,
        frame: t.frame, at: t.at, failed: t.failed})),
      visible: this.ready ? this.visibleCells(this.level).map((c) => this.cellKey(c)) : [],
    };
  }
}

window.TimeMachineViewer = TimeMachineViewer;
