// MCAP (https://mcap.dev/spec): magic, then records (opcode uint8, length uint64, content);
// messages sit in Chunk records, each uncompressed or compressed with lz4 (frame format) or
// zstd. The reader walks the data section record by record, unpacking chunks as it meets
// them; the topics come from the summary section when the writer left one (channels,
// schemas, statistics), else from a first walk.

#include <lz4frame.h>
#include <zlib.h>
#include <zstd.h>

#include <cstring>
#include <fstream>
#include <map>

#include "absl/strings/str_cat.h"
#include "bag/reader.h"
#include "common/status.h"
#include "common/strings.h"

namespace hitpr::bag {
namespace {

constexpr char kMagic[8] = {'\x89', 'M', 'C', 'A', 'P', '0', '\r', '\n'};
constexpr uint64_t kMaxRecord = uint64_t{1} << 31;  // 2 GiB, compressed or not
enum Op : uint8_t {
  kHeader = 0x01,
  kFooter = 0x02,
  kSchema = 0x03,
  kChannel = 0x04,
  kMessage = 0x05,
  kChunk = 0x06,
  kStatistics = 0x0B,
  kDataEnd = 0x0F,
};

// Little-endian fields of one record's content.
class Fields {
 public:
  Fields(absl::string_view b, std::string what) : b_(b), what_(std::move(what)) {}
  template <typename T>
  absl::Status Int(T* v, const char* field) {
    if (b_.size() - pos_ < sizeof(T)) return Short(field, sizeof(T));
    std::memcpy(v, b_.data() + pos_, sizeof(T));  // little-endian host
    pos_ += sizeof(T);
    return absl::OkStatus();
  }
  absl::Status Str(std::string* s, const char* field) {
    uint32_t n = 0;
    HITPR_RETURN_IF_ERROR(Int(&n, field));
    if (b_.size() - pos_ < n) return Short(field, n);
    s->assign(b_.data() + pos_, n);
    pos_ += n;
    return absl::OkStatus();
  }
  // A uint32- or uint64-prefixed byte run.
  template <typename Len>
  absl::Status Bytes(absl::string_view* out, const char* field) {
    Len n = 0;
    HITPR_RETURN_IF_ERROR(Int(&n, field));
    if (b_.size() - pos_ < n) return Short(field, n);
    *out = b_.substr(pos_, n);
    pos_ += n;
    return absl::OkStatus();
  }
  absl::string_view Rest() const { return b_.substr(pos_); }
  absl::Status Short(const char* field, uint64_t need) const {
    return absl::InvalidArgumentError(
        absl::StrCat(what_, ": ", field, " needs ", need, " bytes, ", b_.size() - pos_, " left"));
  }

 private:
  absl::string_view b_;
  std::size_t pos_ = 0;
  std::string what_;
};

struct Channel {
  uint16_t schema = 0;
  std::string topic, encoding;
};

class McapReader;

// Walks the data section: records of the file and, inside each chunk, the chunk's records.
class Walker {
 public:
  Walker(const std::string& path, std::ifstream* in, uint64_t size)
      : path_(path), in_(in), size_(size), offset_(8) {}

  // The next record (opcode and content) of the file or of the chunk being unpacked: true,
  // or false at the data section's end.
  absl::StatusOr<bool> Next(uint8_t* op, absl::string_view* content) {
    for (;;) {
      if (chunk_pos_ < chunk_.size()) {
        const std::size_t left = chunk_.size() - chunk_pos_;
        if (left < 9) return Bad(chunk_at_, "a record header inside the chunk is cut short");
        uint64_t len = 0;
        *op = static_cast<uint8_t>(chunk_[chunk_pos_]);
        std::memcpy(&len, chunk_.data() + chunk_pos_ + 1, 8);
        if (len > left - 9) {
          return Bad(chunk_at_, absl::StrCat("a record of ", len,
                                             " bytes inside the chunk runs "
                                             "past its end (",
                                             left - 9, " bytes left)"));
        }
        *content = absl::string_view(chunk_).substr(chunk_pos_ + 9, len);
        chunk_pos_ += 9 + len;
        return true;
      }
      if (done_ || offset_ + 9 > size_)
        return false;  // clean end (a recording cut between records too)
      char head[9];
      in_->seekg(static_cast<std::streamoff>(offset_));
      if (!in_->read(head, 9)) return Bad(offset_, "cannot read a record header");
      uint64_t len = 0;
      const auto code = static_cast<uint8_t>(head[0]);
      std::memcpy(&len, head + 1, 8);
      if (len > size_ - offset_ - 9 || len > kMaxRecord) {
        return Bad(offset_, absl::StrCat("record 0x", absl::Hex(code, absl::kZeroPad2), " of ", len,
                                         " bytes runs past the end of the file (",
                                         size_ - offset_ - 9, " bytes left)"));
      }
      const uint64_t at = offset_;
      offset_ += 9 + len;
      if (code == kDataEnd || code == kFooter) {
        done_ = true;
        return false;
      }
      // The summary section repeats schemas and channels after DataEnd; the data section
      // has everything a reader needs.
      record_.resize(len);
      if (len > 0 && !in_->read(record_.data(), static_cast<std::streamsize>(len))) {
        return Bad(at, "cannot read the record");
      }
      if (code == kChunk) {
        HITPR_RETURN_IF_ERROR(Unpack(at));
        continue;
      }
      *op = code;
      *content = record_;
      return true;
    }
  }

 private:
  absl::Status Unpack(uint64_t at) {
    Fields f(record_, absl::StrCat(path_, ": chunk at byte ", at));
    uint64_t start = 0, end = 0, raw_size = 0;
    uint32_t crc = 0;
    std::string compression;
    absl::string_view records;
    HITPR_RETURN_IF_ERROR(f.Int(&start, "message_start_time"));
    HITPR_RETURN_IF_ERROR(f.Int(&end, "message_end_time"));
    HITPR_RETURN_IF_ERROR(f.Int(&raw_size, "uncompressed_size"));
    HITPR_RETURN_IF_ERROR(f.Int(&crc, "uncompressed_crc"));
    HITPR_RETURN_IF_ERROR(f.Str(&compression, "compression"));
    HITPR_RETURN_IF_ERROR(f.Bytes<uint64_t>(&records, "records"));
    if (raw_size > kMaxRecord) {
      return Bad(at, absl::StrCat("uncompressed_size ", raw_size, "; at most ", kMaxRecord));
    }
    chunk_.resize(raw_size);
    chunk_pos_ = 0;
    chunk_at_ = at;
    if (compression.empty()) {
      if (records.size() != raw_size) {
        return Bad(at, absl::StrCat("uncompressed records of ", records.size(),
                                    " bytes; uncompressed_size says ", raw_size));
      }
      std::memcpy(chunk_.data(), records.data(), records.size());
    } else if (compression == "zstd") {
      const std::size_t n =
          ZSTD_decompress(chunk_.data(), chunk_.size(), records.data(), records.size());
      if (ZSTD_isError(n) || n != raw_size) {
        return Bad(at, absl::StrCat("zstd: ", ZSTD_isError(n) ? ZSTD_getErrorName(n) : "", " (",
                                    ZSTD_isError(n) ? 0 : n, " of ", raw_size, " bytes)"));
      }
    } else if (compression == "lz4") {
      LZ4F_dctx* ctx = nullptr;
      if (LZ4F_isError(LZ4F_createDecompressionContext(&ctx, LZ4F_VERSION))) {
        return absl::ResourceExhaustedError("lz4: cannot create a decompression context");
      }
      std::size_t out_pos = 0, in_pos = 0;
      std::size_t ret = 1;
      while (ret != 0 && in_pos < records.size() && out_pos <= raw_size) {
        std::size_t out_n = raw_size - out_pos, in_n = records.size() - in_pos;
        ret = LZ4F_decompress(ctx, chunk_.data() + out_pos, &out_n, records.data() + in_pos, &in_n,
                              nullptr);
        if (LZ4F_isError(ret)) break;
        out_pos += out_n;
        in_pos += in_n;
        if (out_n == 0 && in_n == 0) break;
      }
      LZ4F_freeDecompressionContext(ctx);
      if (LZ4F_isError(ret) || ret != 0 || out_pos != raw_size) {
        return Bad(
            at, absl::StrCat(
                    "lz4: ", LZ4F_isError(ret) ? LZ4F_getErrorName(ret) : "the frame is incomplete",
                    " (", out_pos, " of ", raw_size, " bytes)"));
      }
    } else {
      return Bad(at, absl::StrCat("compression ", Quoted(compression),
                                  "; expected none, \"lz4\" or \"zstd\""));
    }
    if (crc != 0) {
      const uint32_t got = static_cast<uint32_t>(
          crc32(0L, reinterpret_cast<const Bytef*>(chunk_.data()), static_cast<uInt>(raw_size)));
      if (got != crc) {
        return Bad(at, absl::StrCat("the uncompressed records' CRC-32 is ", got,
                                    "; the chunk says ", crc, " (damaged)"));
      }
    }
    return absl::OkStatus();
  }

  absl::Status Bad(uint64_t at, const std::string& why) const {
    return absl::InvalidArgumentError(absl::StrCat(path_, ": record at byte ", at, ": ", why));
  }

  const std::string& path_;
  std::ifstream* in_;
  uint64_t size_, offset_;
  bool done_ = false;
  std::string record_, chunk_;
  std::size_t chunk_pos_ = 0;
  uint64_t chunk_at_ = 0;
};

class McapCursor;

class McapReader : public BagReader {
 public:
  static absl::StatusOr<std::unique_ptr<BagReader>> Open(const std::string& path) {
    auto r = std::unique_ptr<McapReader>(new McapReader(path));
    HITPR_RETURN_IF_ERROR(r->Init());
    return std::unique_ptr<BagReader>(std::move(r));
  }
  const std::vector<TopicInfo>& Topics() const override { return topics_; }
  const std::string& path() const override { return path_; }
  absl::StatusOr<std::unique_ptr<MessageCursor>> Read(const std::vector<int>& topics) override;

  // Schema and channel records, wherever they are met.
  absl::Status Note(uint8_t op, absl::string_view content) {
    if (op == kSchema) {
      Fields f(content, absl::StrCat(path_, ": schema record"));
      uint16_t id = 0;
      std::string name;
      HITPR_RETURN_IF_ERROR(f.Int(&id, "id"));
      HITPR_RETURN_IF_ERROR(f.Str(&name, "name"));
      schemas_[id] = name;
    } else if (op == kChannel) {
      Fields f(content, absl::StrCat(path_, ": channel record"));
      uint16_t id = 0;
      Channel c;
      HITPR_RETURN_IF_ERROR(f.Int(&id, "id"));
      HITPR_RETURN_IF_ERROR(f.Int(&c.schema, "schema_id"));
      HITPR_RETURN_IF_ERROR(f.Str(&c.topic, "topic"));
      HITPR_RETURN_IF_ERROR(f.Str(&c.encoding, "message_encoding"));
      if (channels_.count(id) == 0) channels_[id] = c;
      TopicIndex(id);
    }
    return absl::OkStatus();
  }

  // The topic index of channel `id` (channels of one topic share it); -1 when unknown.
  int TopicIndex(uint16_t id) {
    auto c = channels_.find(id);
    if (c == channels_.end()) return -1;
    for (std::size_t i = 0; i < topics_.size(); ++i) {
      if (topics_[i].name == c->second.topic) return static_cast<int>(i);
    }
    TopicInfo t;
    t.name = c->second.topic;
    auto s = schemas_.find(c->second.schema);
    t.type = s == schemas_.end() ? "" : s->second;
    t.encoding = c->second.encoding == "cdr" ? Encoding::kCdr : Encoding::kRos1;
    if (c->second.encoding != "cdr" && c->second.encoding != "ros1") {
      t.type += " (message encoding " + Escaped(c->second.encoding) + ", not read)";
    }
    topics_.push_back(t);
    return static_cast<int>(topics_.size()) - 1;
  }

 private:
  friend class McapCursor;
  explicit McapReader(std::string path) : path_(std::move(path)) {}

  absl::Status OpenFile(std::ifstream* in, uint64_t* size) const {
    in->open(path_, std::ios::binary);
    if (!*in) return absl::NotFoundError(absl::StrCat(path_, ": cannot open"));
    in->seekg(0, std::ios::end);
    *size = static_cast<uint64_t>(in->tellg());
    in->seekg(0);
    char magic[8] = {};
    if (*size < 8 || !in->read(magic, 8) || std::memcmp(magic, kMagic, 8) != 0) {
      return absl::InvalidArgumentError(
          absl::StrCat(path_, ": not an MCAP file (no \\x89MCAP0 magic at the start)"));
    }
    return absl::OkStatus();
  }

  absl::Status Init() {
    std::ifstream in;
    uint64_t size = 0;
    HITPR_RETURN_IF_ERROR(OpenFile(&in, &size));
    if (ReadSummary(in, size)) return absl::OkStatus();
    // No summary: one walk over the data section counts each topic's messages.
    schemas_.clear();
    channels_.clear();
    topics_.clear();
    Walker w(path_, &in, size);
    uint8_t op = 0;
    absl::string_view content;
    for (;;) {
      HITPR_ASSIGN_OR_RETURN(bool more, w.Next(&op, &content));
      if (!more) break;
      HITPR_RETURN_IF_ERROR(Note(op, content));
      if (op == kMessage) {
        uint16_t channel = 0;
        if (content.size() < 2)
          return absl::InvalidArgumentError(path_ + ": a message record of under 2 bytes");
        std::memcpy(&channel, content.data(), 2);
        const int t = TopicIndex(channel);
        if (t >= 0) ++topics_[t].messages;
      }
    }
    return absl::OkStatus();
  }

  // The summary section (Footer.summary_start): schemas, channels and the message counts of
  // the Statistics record. False when there is none or it cannot be read (then a walk).
  bool ReadSummary(std::ifstream& in, uint64_t size) {
    if (size < 8 + 8 + 29) return false;
    char foot[29 + 8];
    in.seekg(static_cast<std::streamoff>(size - 37));
    if (!in.read(foot, 37) || std::memcmp(foot + 29, kMagic, 8) != 0 || foot[0] != kFooter) {
      in.clear();
      return false;
    }
    uint64_t len = 0, start = 0;
    std::memcpy(&len, foot + 1, 8);
    std::memcpy(&start, foot + 9, 8);
    if (len != 20 || start == 0 || start >= size - 37) return false;
    std::string summary(size - 37 - start, '\0');
    in.seekg(static_cast<std::streamoff>(start));
    if (!in.read(summary.data(), static_cast<std::streamsize>(summary.size()))) {
      in.clear();
      return false;
    }
    std::map<uint16_t, uint64_t> counts;
    bool have_counts = false;
    for (std::size_t p = 0; p + 9 <= summary.size();) {
      const auto op = static_cast<uint8_t>(summary[p]);
      uint64_t n = 0;
      std::memcpy(&n, summary.data() + p + 1, 8);
      if (n > summary.size() - p - 9) return false;
      const absl::string_view content(summary.data() + p + 9, n);
      p += 9 + n;
      if (op == kSchema || op == kChannel) {
        if (!Note(op, content).ok()) return false;
      } else if (op == kStatistics) {
        Fields f(content, path_);
        uint64_t messages = 0, t0 = 0, t1 = 0;
        uint16_t schema_count = 0;
        uint32_t c32 = 0, map_bytes = 0;
        if (!f.Int(&messages, "").ok() || !f.Int(&schema_count, "").ok() || !f.Int(&c32, "").ok() ||
            !f.Int(&c32, "").ok() || !f.Int(&c32, "").ok() || !f.Int(&c32, "").ok() ||
            !f.Int(&t0, "").ok() || !f.Int(&t1, "").ok() || !f.Int(&map_bytes, "").ok() ||
            map_bytes % 10 != 0) {
          return false;
        }
        for (uint32_t k = 0; k < map_bytes / 10; ++k) {
          uint16_t id = 0;
          uint64_t count = 0;
          if (!f.Int(&id, "").ok() || !f.Int(&count, "").ok()) return false;
          counts[id] = count;
        }
        have_counts = true;
      }
    }
    if (!have_counts) return false;  // counts come from a walk then
    for (const auto& [id, count] : counts) {
      const int t = TopicIndex(id);
      if (t >= 0) topics_[t].messages += count;
    }
    return !topics_.empty();
  }

  std::string path_;
  std::map<uint16_t, std::string> schemas_;
  std::map<uint16_t, Channel> channels_;
  std::vector<TopicInfo> topics_;
};

class McapCursor : public MessageCursor {
 public:
  McapCursor(McapReader* reader, const std::vector<int>& topics) : reader_(reader) {
    for (int t : topics) wanted_.push_back(t);
  }
  absl::Status Init() {
    uint64_t size = 0;
    HITPR_RETURN_IF_ERROR(reader_->OpenFile(&in_, &size));
    walker_ = std::make_unique<Walker>(reader_->path_, &in_, size);
    return absl::OkStatus();
  }
  absl::StatusOr<bool> Next(BagMessage* out) override {
    uint8_t op = 0;
    absl::string_view content;
    for (;;) {
      HITPR_ASSIGN_OR_RETURN(bool more, walker_->Next(&op, &content));
      if (!more) return false;
      if (op != kMessage) {
        HITPR_RETURN_IF_ERROR(reader_->Note(op, content));
        continue;
      }
      // channel_id uint16, sequence uint32, log_time uint64, publish_time uint64, data.
      if (content.size() < 22) {
        return absl::InvalidArgumentError(absl::StrCat(reader_->path_, ": a message record of ",
                                                       content.size(), " bytes; at least 22"));
      }
      uint16_t channel = 0;
      uint64_t log_time = 0;
      std::memcpy(&channel, content.data(), 2);
      std::memcpy(&log_time, content.data() + 6, 8);
      const int t = reader_->TopicIndex(channel);
      if (t < 0) {
        return absl::InvalidArgumentError(absl::StrCat(reader_->path_, ": a message on channel ",
                                                       channel,
                                                       ", which no channel record defines"));
      }
      if (std::find(wanted_.begin(), wanted_.end(), t) == wanted_.end()) continue;
      out->topic = t;
      out->log_time_ns = static_cast<int64_t>(log_time);
      out->data.assign(content.data() + 22, content.size() - 22);
      return true;
    }
  }

 private:
  McapReader* reader_;
  std::vector<int> wanted_;
  std::ifstream in_;
  std::unique_ptr<Walker> walker_;
};

absl::StatusOr<std::unique_ptr<MessageCursor>> McapReader::Read(const std::vector<int>& topics) {
  auto c = std::make_unique<McapCursor>(this, topics);
  HITPR_RETURN_IF_ERROR(c->Init());
  return std::unique_ptr<MessageCursor>(std::move(c));
}

}  // namespace

absl::StatusOr<std::unique_ptr<BagReader>> OpenMcap(const std::string& path) {
  return McapReader::Open(path);
}

}  // namespace hitpr::bag
